"""The wider training world (issue 16): every scan pattern, airframe family, range 1-300 m, with
reflectivity present, absent or on another vendor's scale, range noise 2-5 cm, partial occlusion.

Opt-in: `build_dataset` draws these scenes only with ``wide_every > 0``; the default world (lone
quadcopters and birds under the 18° rosette, and the show scenes) is drawn exactly as before.

A scene: one sensor model (`liswarm.sim.scan_patterns`), a handful of objects of the
`liswarm.sim.airframes` families on straight lines inside the pattern's field of view, birds
alone or in flocks of 3-6. Per scene the reflectivity is kept (Livox 0-255), removed (NaN: PCD,
NPY, CSV and most ROS dumps carry none) or rescaled (another vendor's scale); per object a share
is partly occluded (the points beyond a random plane through it are removed in every frame).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

__all__ = ["REFLECTIVITY_MODES", "SENSORS", "WideScene", "real_case_scene", "wide_scene"]

SENSORS = ("rosette18", "avia", "tele15", "mid360")
REFLECTIVITY_MODES = {"present": 0.45, "absent": 0.35, "rescaled": 0.2}  # mode: share of scenes
OCCLUDED_SHARE = 0.2
THINNED_SHARE = 0.5
CAPPED_SHARE = 0.25
NEAR_SHARE = 0.25  # objects drawn within 10 m (log-uniform), where counter-UAV meets them first
RANGE_M = (1.0, 300.0)
# farthest range worth drawing per sensor [m]: a Mid-360 sees a drone out to ~100 m at best
FAR_M = {"mid360": 130.0}
DRONE_REFLECTIVITY = (45.0, 15.0, 8.0, 120.0)  # as liswarm.sim.scene (mean, sd, min, max)
BIRD_REFLECTIVITY = (32.0, 12.0, 5.0, 100.0)


@dataclasses.dataclass
class WideScene:
    """A simulated scene and its truth by object id.

    Attributes:
        sim: the `Simulation`.
        kinds: int [ids], 0 drone / 1 bird.
        speed, span, reflectivity: float32 [ids]: true speed [m/s], size [m], mean reflectivity.
        family: str [ids], the airframe family (`liswarm.sim.airframes.FAMILIES`).
        sensor: the sensor model name.
        reflectivity_mode: "present", "absent" or "rescaled".
        occlusion: {object id: normal of its occluding plane [3]} plus "scale" (of a rescaled
            reflectivity), "keep" (share of returns kept), optionally "returns" ((fewest, most)
            returns an object keeps a frame) and "seed" (of the thinning).
    """

    sim: object
    kinds: np.ndarray
    speed: np.ndarray
    span: np.ndarray
    reflectivity: np.ndarray
    family: np.ndarray
    sensor: str
    reflectivity_mode: str
    occlusion: dict

    def frames(self):
        """The scene's frames with its reflectivity mode, thinning and occlusions applied."""
        scale = self.occlusion.get("scale", 1.0)
        planes = {k: v for k, v in self.occlusion.items() if isinstance(k, int)}
        thin = np.random.default_rng(self.occlusion.get("seed", 0))
        for frame in self.sim.frames():
            keep = thin.random(frame.point_count) < self.occlusion.get("keep", 1.0)
            if "returns" in self.occlusion:  # each object keeps a random subset of this many returns
                lo, hi = self.occlusion["returns"]
                for oid in np.unique(frame.truth[frame.truth >= 0]):
                    on = np.flatnonzero(frame.truth == oid)
                    keep[on] = False
                    keep[thin.choice(on, min(len(on), int(thin.integers(lo, hi + 1))), replace=False)] = True
            for oid, normal in planes.items():
                on = frame.truth == oid
                if on.sum() > 1:
                    p = frame.points[on].astype(np.float64)
                    keep[np.flatnonzero(on)[(p - p.mean(axis=0)) @ normal > 0.0]] = False
            refl = frame.reflectivity[keep]
            if self.reflectivity_mode == "absent":
                refl = np.full(len(refl), np.nan, np.float32)
            elif self.reflectivity_mode == "rescaled":
                refl = np.clip(np.round(refl * scale), 0, 255).astype(np.float32)
            yield dataclasses.replace(frame, points=frame.points[keep], reflectivity=refl,
                                      offset_s=frame.offset_s[keep], truth=frame.truth[keep])


def _direction(rng, p):
    """A unit direction in the sensor frame, inside 80 % of pattern ``p``'s field of view."""
    if p.kind == "spin":
        lo, hi = p.elevation_deg
        az, el = rng.uniform(-math.pi, math.pi), math.radians(rng.uniform(lo + 0.2 * (hi - lo), hi - 0.2 * (hi - lo)))
    else:
        r, phi = 0.8 * math.sqrt(rng.uniform()), rng.uniform(0, 2 * math.pi)
        az, el = r * math.cos(phi) * math.radians(p.fov_h_deg / 2), r * math.sin(phi) * math.radians(p.fov_v_deg / 2)
    return np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])


def _sensor(rng, name):
    from liswarm.sim.scan_patterns import sensor_for

    pitch = {"rosette18": 12.0, "mid360": 0.0}.get(name, float(rng.uniform(0.0, 25.0)))
    return sensor_for(name, range_noise_m=float(rng.uniform(0.02, 0.05)), pitch_deg=pitch)


def _draw(rng, sensor, variants, count, seconds):
    """Per object: (variant, span, start [3], velocity [3]); birds may bring a flock."""
    from liswarm.sim.airframes import FAMILIES
    from liswarm.sim.scan_patterns import pattern
    from liswarm.sim.simulation import sensor_in_view

    p = pattern(sensor.model)
    origin, R = np.asarray(sensor.position), sensor.rotation
    drones = [v for v in variants if FAMILIES[v.family][0] == "drone"]
    birds = [v for v in variants if FAMILIES[v.family][0] == "bird"]
    far = min(FAR_M.get(sensor.model, RANGE_M[1]), RANGE_M[1])
    view = lambda q: bool(sensor_in_view(sensor, q[None])[0])  # noqa: E731
    out = []
    while len(out) < count:
        bird = rng.random() < 0.5
        v = (birds if bird else drones)[int(rng.integers(len(birds if bird else drones)))]
        span = float(rng.uniform(*v.span_m))
        near = max(RANGE_M[0], 1.5 * span)
        u = rng.random()
        if u < NEAR_SHARE:
            r = float(np.exp(rng.uniform(math.log(near), math.log(max(near, 10.0)))))
        else:
            r = float(np.exp(rng.uniform(math.log(near), math.log(far)))) if u < 0.7 else rng.uniform(near, far)
        mid = origin + r * (R @ _direction(rng, p))
        fast = v.family in ("fixed_wing", "vtol")
        hover = not bird and not fast and rng.random() < 0.2
        speed = 0.0 if hover else rng.uniform(*((10.0, 30.0) if fast else (2.0, 18.0)))
        vel = np.zeros(3)
        for _ in range(10):
            d = rng.normal(size=3)
            d[2] *= 0.3
            cand = d / np.linalg.norm(d) * speed
            a, b = mid - cand * seconds / 2, mid + cand * seconds / 2
            ok = view(a) and view(b)
            if ok and min(np.linalg.norm(a - origin), np.linalg.norm(b - origin)) >= near:
                vel = cand
                break
        group = int(rng.integers(3, 7)) if bird and rng.random() < 0.3 else 1  # a flock
        for k in range(min(group, count - len(out))):
            # flock mates a few metres apart, closer near the sensor so they stay in view
            jitter = rng.normal(0, min(1.0 + 0.5 * span, 0.03 * r), 3) * (k > 0)
            out.append((v, span * rng.uniform(0.9, 1.1) if k else span, mid + jitter - vel * seconds / 2,
                        vel + rng.normal(0, 0.2, 3) * (k > 0)))
    return out


def wide_scene(rng: np.random.Generator, count: int, seconds: float, *, sensors=SENSORS, device=None) -> WideScene:
    """One scene of the wider world with ``count`` objects, seen by one of ``sensors`` for ``seconds``."""
    from liswarm.sim.scene import LinearGroup, Motion, ObjectTable, object_table
    from liswarm.sim.simulation import Simulation, _library

    name = str(sensors[int(rng.integers(len(sensors)))])
    sensor = _sensor(rng, name)
    lib = _library(True)
    drawn = _draw(rng, sensor, lib.airframes, count, seconds)
    from liswarm.sim.airframes import FAMILIES

    tables, kinds, family = [], [], []
    for i, (v, span, _, _) in enumerate(drawn):
        bird = FAMILIES[v.family][0] == "bird"
        mean, sd, lo, hi = BIRD_REFLECTIVITY if bird else DRONE_REFLECTIVITY
        refl = float(np.clip(rng.normal(mean, sd), lo, hi))
        flap = float(rng.uniform(*v.flap_hz)) if v.phases > 1 else 0.0
        tables.append(object_table("bird" if bird else "drone", 1, first_id=i, span=[span], refl=[refl], mesh=v.mesh,
                                   phases=v.phases, flap_hz=[flap], flap_phase0=[rng.uniform()],
                                   yaw=[rng.uniform(-np.pi, np.pi)], species=[v.family[:8]]))
        kinds.append(int(bird))
        family.append(v.family)
    objects = ObjectTable.concat(tables)
    n = len(drawn)
    group = LinearGroup(index=np.arange(n), p0=np.array([d[2] for d in drawn]), v=np.array([d[3] for d in drawn]),
                        wander_m=np.zeros((n, 3)), wander_hz=np.zeros(n), wander_phase=np.zeros((n, 3)))
    sim = Simulation(sensor=sensor, seconds=seconds, seed=int(rng.integers(2**31)), objects=objects,
                     motion=Motion(objects, linear=[group]), device=device, airframes=True)
    modes = list(REFLECTIVITY_MODES)
    mode = modes[int(rng.choice(len(modes), p=list(REFLECTIVITY_MODES.values())))]
    # a share of the scenes keeps only some returns: dark carbon frames, wet birds, a sensor's
    # driver publishing short frames (a real Avia frame of a quadcopter at 2 m held 8-20 returns)
    keep = float(np.exp(rng.uniform(math.log(0.02), 0.0))) if rng.random() < THINNED_SHARE else 1.0
    occlusion = {"scale": float(rng.uniform(0.3, 2.0)), "keep": keep, "seed": int(rng.integers(2**31))}
    if rng.random() < CAPPED_SHARE:  # or each object keeps a few returns a frame, whatever its size
        fewest = int(rng.integers(3, 11))
        occlusion["returns"] = (fewest, fewest + int(rng.integers(5, 16)))
    for i in range(n):
        if rng.random() < OCCLUDED_SHARE:
            normal = rng.normal(size=3)
            occlusion[i] = normal / np.linalg.norm(normal)
    return WideScene(sim, np.array(kinds), np.array([np.linalg.norm(d[3]) for d in drawn], np.float32),
                     np.array([d[1] for d in drawn], np.float32), np.asarray(objects.reflectivity, np.float32),
                     np.array(family), name, mode, occlusion)


def real_case_scene(kind: str = "drone", *, seed: int = 0, span_m: float = 0.6, range_m: float = 2.0,
                    returns=(8, 20), seconds: float = 3.0, device=None) -> WideScene:
    """A scene built like issue 16's real recording: a Livox Avia, one quadcopter (``kind``
    "drone", with landing gear and a payload) or a flapping bird of ``span_m`` hovering or
    drifting ``range_m`` away, xyz only (no reflectivity), each frame keeping a random subset of
    ``returns`` = (fewest, most) of its returns (the sensor gives a few hundred at 2 m)."""
    from liswarm.sim.scene import LinearGroup, Motion, object_table
    from liswarm.sim.simulation import Simulation, _library

    rng = np.random.default_rng(seed)
    sensor = _sensor(rng, "avia")
    sensor = dataclasses.replace(sensor, pitch_deg=0.0)
    lib = _library(True)
    family = "quad" if kind == "drone" else "bird_flap"
    variants = [v for v in lib.airframes if v.family == family]
    v = variants[2] if kind == "drone" else min(variants, key=lambda x: abs(sum(x.span_m) / 2 - span_m))
    flap = float(rng.uniform(*v.flap_hz)) if v.phases > 1 else 0.0
    objects = object_table(kind, 1, first_id=0, span=[span_m], refl=[40.0], mesh=v.mesh, phases=v.phases,
                           flap_hz=[flap], flap_phase0=[rng.uniform()], yaw=[rng.uniform(-np.pi, np.pi)],
                           species=[family])
    from liswarm.sim.scan_patterns import pattern

    direction = _direction(rng, pattern("avia")) * np.array([1.0, 0.3, 0.3])  # not at the FOV's edge
    p0 = np.asarray(sensor.position) + range_m * direction / np.linalg.norm(direction)
    vel = rng.normal(0, 0.1, 3)
    group = LinearGroup(index=np.arange(1), p0=p0[None], v=vel[None], wander_m=np.zeros((1, 3)), wander_hz=np.zeros(1),
                        wander_phase=np.zeros((1, 3)))
    sim = Simulation(sensor=sensor, seconds=seconds, seed=int(rng.integers(2**31)), objects=objects,
                     motion=Motion(objects, linear=[group]), device=device, airframes=True)
    return WideScene(sim, np.array([int(kind == "bird")]), np.array([np.linalg.norm(vel)], np.float32),
                     np.array([span_m], np.float32), np.array([40.0], np.float32), np.array([family]), "avia",
                     "absent", {"scale": 1.0, "returns": tuple(returns), "seed": int(rng.integers(2**31))})
