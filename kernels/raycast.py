"""Warp kernels of the LiDAR simulator: rosette beams, ray casting, the return model.

One frame is three launches: `generate_rosette_beams` (one ray per beam, each at its own
time), `cast_rays` (closest hit against the static clutter mesh and the moving objects, each
posed at the ray's time) and `model_returns` (detection probability, range noise, measured
reflectivity). Wrappers: liswarm/sim/raycast.py.
"""

import warp as wp

wp.set_module_options({"enable_backward": False})

NO_HIT = wp.constant(-2)  # hit_object_out value of a ray that hit nothing
STATIC_HIT = wp.constant(-1)  # hit_object_out value of a ray that hit the clutter mesh


@wp.kernel
def generate_rosette_beams(
    origin: wp.vec3,  # sensor position [m]
    rotation: wp.mat33,  # sensor-to-world rotation
    beam_period_s: float,  # time between beams [s]
    phase_a: float,  # prism angles at the frame start [rad] (reduced mod 2π on the host)
    phase_b: float,
    omega_a: float,  # prism angular rates [rad/s]
    omega_b: float,
    deflection: float,  # deflection of each prism [rad]; the two together reach the FOV edge
    footprint_radius: float,  # half the beam divergence [rad]
    samples: int,  # sub-rays per beam, spread over the footprint
    seed: int,
    # outputs
    origins_out: wp.array(dtype=wp.vec3),  # [beams · samples]
    directions_out: wp.array(dtype=wp.vec3),
    times_out: wp.array(dtype=wp.float32),  # time after the frame start [s]
):
    tid = wp.tid()
    beam = tid / samples
    k = tid - beam * samples
    t = float(beam) * beam_period_s
    a = phase_a + omega_a * t
    b = phase_b + omega_b * t
    # first-order Risley pair: the two prism deflections add as rotating 2D vectors
    dy = deflection * (wp.cos(a) + wp.cos(b))
    dz = deflection * (wp.sin(a) + wp.sin(b))
    if footprint_radius > 0.0:
        # sub-ray k on a golden-angle spiral over the divergence disc, turned at random per beam
        state = wp.rand_init(seed, beam)
        turn = wp.randf(state)
        rad = footprint_radius * wp.sqrt((float(k) + 0.5) / float(samples))
        ang = 6.283185307 * (turn + 0.618034 * float(k))
        dy = dy + rad * wp.cos(ang)
        dz = dz + rad * wp.sin(ang)
    theta = wp.sqrt(dy * dy + dz * dz)
    local = wp.vec3(1.0, 0.0, 0.0)
    if theta > 0.0:
        s = wp.sin(theta) / theta
        local = wp.vec3(wp.cos(theta), s * dy, s * dz)
    origins_out[tid] = origin
    directions_out[tid] = rotation * local
    times_out[tid] = t


@wp.func
def _pose_rotation(q0: wp.quat, q1: wp.quat, a: float):
    # normalised lerp on the short arc: rotations change little within one frame
    q1s = q1
    if wp.dot(q0, q1) < 0.0:
        q1s = -q1
    return wp.normalize(q0 * (1.0 - a) + q1s * a)


@wp.kernel
def cast_rays(
    origins: wp.array(dtype=wp.vec3),  # [ray_count] world [m]
    directions: wp.array(dtype=wp.vec3),  # [ray_count] unit
    times: wp.array(dtype=wp.float32),  # [ray_count] time after the frame start [s]
    max_range: float,  # [m]
    static_mesh: wp.uint64,
    static_enabled: int,
    static_reflectivity: wp.array(dtype=wp.float32),  # [face_count] of the static mesh
    bvh: wp.uint64,  # swept boxes of the moving items this frame
    bvh_enabled: int,
    item_object: wp.array(dtype=wp.int32),  # [item_count] object id of each BVH item
    item_pos0: wp.array(dtype=wp.vec3),  # position at the frame start [m]
    item_pos1: wp.array(dtype=wp.vec3),  # position at the frame end [m]
    item_rot0: wp.array(dtype=wp.quat),  # local-to-world rotation at the frame start
    item_rot1: wp.array(dtype=wp.quat),
    item_scale: wp.array(dtype=wp.float32),  # local mesh units to metres
    item_mesh: wp.array(dtype=wp.int32),  # first mesh of the item's type in mesh_ids
    item_mesh_phases: wp.array(dtype=wp.int32),  # meshes per flap cycle (1 = rigid)
    item_flap_phase0: wp.array(dtype=wp.float32),  # flap phase at the frame start [cycles, 0-1]
    item_flap_hz: wp.array(dtype=wp.float32),
    item_reflectivity: wp.array(dtype=wp.float32),
    frame_duration_s: float,
    mesh_ids: wp.array(dtype=wp.uint64),
    # outputs
    hit_t_out: wp.array(dtype=wp.float32),  # range of the closest hit [m]
    hit_object_out: wp.array(dtype=wp.int32),  # object id, STATIC_HIT or NO_HIT
    hit_cos_out: wp.array(dtype=wp.float32),  # |cos| of the incidence angle
    hit_reflectivity_out: wp.array(dtype=wp.float32),  # reflectivity of the surface hit
):
    tid = wp.tid()
    o = origins[tid]
    d = directions[tid]
    t_ray = times[tid]
    best = float(max_range)
    obj = int(NO_HIT)
    cos_i = float(0.0)
    refl = float(0.0)
    if static_enabled != 0:
        hs = wp.mesh_query_ray(static_mesh, o, d, best)
        if hs.result:
            best = hs.t
            obj = STATIC_HIT
            cos_i = wp.abs(wp.dot(hs.normal, d))
            refl = static_reflectivity[hs.face]
    if bvh_enabled != 0:
        a = wp.clamp(t_ray / frame_duration_s, 0.0, 1.0)
        query = wp.bvh_query_ray(bvh, o, d)
        item = int(0)
        while wp.bvh_query_next(query, item, best):
            # pose of the object at this ray's own time: fast objects smear within a frame
            p = wp.lerp(item_pos0[item], item_pos1[item], a)
            r = _pose_rotation(item_rot0[item], item_rot1[item], a)
            s = item_scale[item]
            r_inv = wp.quat_inverse(r)
            lo = wp.quat_rotate(r_inv, o - p) / s
            ld = wp.quat_rotate(r_inv, d)
            m = item_mesh[item]
            phases = item_mesh_phases[item]
            if phases > 1:
                ph = item_flap_phase0[item] + item_flap_hz[item] * t_ray
                ph = ph - wp.floor(ph)
                m = m + wp.min(int(ph * float(phases)), phases - 1)
            hq = wp.mesh_query_ray(mesh_ids[m], lo, ld, best / s)
            if hq.result:
                tw = hq.t * s
                if tw < best:
                    best = tw
                    obj = item_object[item]
                    cos_i = wp.abs(wp.dot(wp.quat_rotate(r, hq.normal), d))
                    refl = item_reflectivity[item]
    hit_t_out[tid] = best
    hit_object_out[tid] = obj
    hit_cos_out[tid] = cos_i
    hit_reflectivity_out[tid] = refl


@wp.kernel
def model_returns(
    origins: wp.array(dtype=wp.vec3),  # [beams · samples], the sub-rays of cast_rays
    directions: wp.array(dtype=wp.vec3),
    hit_t: wp.array(dtype=wp.float32),
    hit_object: wp.array(dtype=wp.int32),
    hit_cos: wp.array(dtype=wp.float32),
    hit_reflectivity: wp.array(dtype=wp.float32),
    samples: int,  # sub-rays per beam
    reference_range: float,  # [m] where reflectivity 100 at normal incidence returns half the beams
    steepness: float,  # k of P = S^k / (1 + S^k)
    max_range: float,  # [m]
    range_noise: float,  # standard deviation [m]
    false_return_rate: float,  # per beam
    seed: int,
    # outputs (one row per beam)
    points_out: wp.array(dtype=wp.vec3),
    reflectivity_out: wp.array(dtype=wp.float32),  # measured, Livox 0-255 scale
    truth_out: wp.array(dtype=wp.int32),  # object id, -1 background / clutter / spurious
    probability_out: wp.array(dtype=wp.float32),  # detection probability of the hit (0 for no hit)
    returned_out: wp.array(dtype=wp.int32),  # 1 when the beam gives a point
):
    beam = wp.tid()
    first = beam * samples
    # first return: the closest sub-ray hit; its object's share of the footprint scales the energy
    best = int(-1)
    best_t = float(max_range)
    for k in range(samples):
        if hit_object[first + k] != NO_HIT and hit_t[first + k] <= best_t:
            best_t = hit_t[first + k]
            best = first + k
    state = wp.rand_init(seed, beam)
    u = wp.randf(state)
    noise = wp.randn(state)
    noise_refl = wp.randn(state)
    prob = float(0.0)
    ret = int(0)
    r = float(0.0)
    refl = float(0.0)
    truth = int(-1)
    o = origins[first]
    d = directions[first]
    if best >= 0:
        obj = hit_object[best]
        share = float(0.0)
        for k in range(samples):
            if hit_object[first + k] == obj and hit_t[first + k] < best_t + 1.0:
                share = share + 1.0
        share = share / float(samples)
        d = directions[best]
        r = best_t
        # received signal ∝ ρ·cosθ/r² (times the footprint share), S = 1 gives a 50 % detection
        q = reference_range / r
        signal = (hit_reflectivity[best] / 100.0) * hit_cos[best] * share * q * q
        sk = wp.pow(wp.max(signal, 1.0e-12), steepness)
        prob = sk / (1.0 + sk)
        if u < prob:
            ret = 1
            r = r + range_noise * noise
            refl = hit_reflectivity[best] * (0.55 + 0.45 * hit_cos[best]) * (1.0 + 0.08 * noise_refl)
            if obj >= 0:
                truth = obj
    elif u < false_return_rate:
        # spurious return (dust, electronics) at a uniform range
        ret = 1
        r = 2.0 + (max_range - 2.0) * wp.randf(state)
        refl = 2.0 + 10.0 * wp.randf(state)
    points_out[beam] = o + d * r
    reflectivity_out[beam] = wp.clamp(wp.floor(refl + 0.5), 0.0, 255.0)
    truth_out[beam] = truth
    probability_out[beam] = prob
    returned_out[beam] = ret
