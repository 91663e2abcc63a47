"""`Simulation`: a scenario rendered frame by frame with the Warp ray caster, plus its truth."""

from __future__ import annotations

import math
from collections.abc import Iterator

import numpy as np

from liswarm.errors import InputError
from liswarm.frame import Frame
from liswarm.sim.config import ScenarioConfig, SensorConfig, TargetSpec

__all__ = ["Simulation", "sensor_in_view", "simulate", "simulate_targets"]

_LIBRARIES: dict = {}


def _library(airframes: bool = False):
    """The mesh library, built once per process; with ``airframes`` the wider world's meshes are
    appended after the original ones (which keep their indices)."""
    if airframes not in _LIBRARIES:
        from liswarm.sim.meshes import build_library

        _LIBRARIES[airframes] = build_library(airframes=airframes)
    return _LIBRARIES[airframes]


def _stream_seed(seed: int, *keys: int) -> int:
    """A 31-bit seed for one random stream (frame, purpose) of a scenario."""
    return int(np.random.SeedSequence([int(seed), *map(int, keys)]).generate_state(1)[0] & 0x7FFFFFFF)


class Simulation:
    """A scenario ready to render; frames are cast on demand, deterministically per seed.

    Attributes:
        config: the ScenarioConfig (None for `simulate_targets`).
        sensor: the SensorConfig.
        frame_count: frames in the scenario.
        frame_period_s: time between frame starts [s].
        plan: ShowPlan of the drones, or None.
        faults: InjectedFault list, by time.
        clutter: ClutterScene or None.
    """

    def __init__(self, *, sensor: SensorConfig, seconds: float, seed: int, objects, motion, plan=None,
                 faults=(), clutter=None, device=None, config=None, airframes=False):
        self.config = config
        self.airframes = bool(airframes)  # cast with the wider world's meshes (liswarm.sim.airframes)
        self.sensor = sensor
        self.seed = int(seed)
        self.frame_period_s = 1.0 / sensor.frame_rate_hz
        self.frame_count = max(1, int(math.ceil(seconds * sensor.frame_rate_hz - 1e-9)))
        self.plan = plan
        self.clutter = clutter
        self._objects = objects
        self._motion = motion
        self._fault_motion = list(faults)
        self.faults = [f.event() for f in self._fault_motion]
        self._device = device
        self._caster = None
        self._counts: dict[int, np.ndarray] = {}
        self._truth = None

    # -- objects and truth ---------------------------------------------------------------
    @property
    def objects(self) -> dict:
        """Per object: object_id, kind ("drone" / "bird" / "debris"), span_m, reflectivity, species."""
        return self._objects.public()

    @property
    def device(self) -> str:
        return self._get_caster().device

    def positions_at(self, object_ids, t_s: float) -> np.ndarray:
        """Exact positions [m] of ``object_ids`` at time ``t_s`` [s], float64 [n, 3]."""
        ids = np.asarray(object_ids, dtype=np.int64)
        if ids.size and (ids.min() < 0 or ids.max() >= self._objects.count):
            raise InputError(f"object_ids: ids must be in [0, {self._objects.count}), got {ids.min()}..{ids.max()}")
        return self._motion.positions(float(t_s))[ids]

    def pose_at(self, object_ids, t_s: float):
        """(positions [n, 3] [m], quaternions (x, y, z, w) [n, 4], active bool [n]) at ``t_s`` [s]."""
        ids = np.asarray(object_ids, dtype=np.int64)
        pos, quat, active, _ = self._motion.state(float(t_s))
        return pos[ids], quat[ids], active[ids]

    def in_view(self, positions) -> np.ndarray:
        """Whether each position [n, 3] lies in the field of view and within max range."""
        return sensor_in_view(self.sensor, positions)

    @property
    def truth(self) -> dict:
        """One row per active object per frame (numpy arrays).

        Columns: frame, time_s (frame start), object_id, kind, x, y, z (at time_s) [m],
        vx, vy, vz [m/s], in_fov (bool), points (returns the object gave in that frame).
        Renders any frame not yet rendered (to count its points).
        """
        if self._truth is None:
            for i in range(self.frame_count):
                if i not in self._counts:
                    self.render(i)
            self._truth = self._build_truth()
        return self._truth

    def _build_truth(self) -> dict:
        n = self._objects.count
        cols: dict[str, list] = {k: [] for k in ("frame", "time_s", "object_id", "kind", "x", "y", "z",
                                                 "vx", "vy", "vz", "in_fov", "points")}
        h = 1e-3
        for i in range(self.frame_count):
            t = i * self.frame_period_s
            pos, _, active, _ = self._motion.state(t)
            vel = (self._motion.positions(t + h) - self._motion.positions(max(t - h, 0.0))) / (t + h - max(t - h, 0.0))
            rows = np.nonzero(active)[0]
            cols["frame"].append(np.full(rows.size, i, dtype=np.int64))
            cols["time_s"].append(np.full(rows.size, t))
            cols["object_id"].append(self._objects.object_id[rows])
            cols["kind"].append(self._objects.kind[rows])
            for j, k in enumerate("xyz"):
                cols[k].append(pos[rows, j])
                cols["v" + k].append(vel[rows, j])
            cols["in_fov"].append(self.in_view(pos[rows]))
            cols["points"].append(self._counts[i][rows] if n else np.zeros(0, np.int64))
        return {k: np.concatenate(v) if v else np.zeros(0) for k, v in cols.items()}

    # -- rendering -------------------------------------------------------------------------
    def _get_caster(self):
        if self._caster is None:
            from liswarm.sim.raycast import RayCaster

            lib = _library(self.airframes)
            meshes = [(np.asarray(m.vertices), np.asarray(m.faces)) for m in lib.meshes]
            static = None
            if self.clutter is not None:
                static = (self.clutter.vertices, self.clutter.faces, self.clutter.reflectivity)
            self._caster = RayCaster(meshes, static, device=self._device)
            # bounding radius of a bird covers every wing phase
            rad = self._caster.mesh_radius.copy()
            for first in lib.bird.values():
                rad[first:first + 8] = rad[first:first + 8].max()
            for v in lib.airframes:  # the wider world's flapping birds likewise
                rad[v.mesh:v.mesh + v.phases] = rad[v.mesh:v.mesh + v.phases].max()
            self._caster.mesh_radius = rad
        return self._caster

    def _items(self, t0: float, t1: float) -> dict:
        pos0, q0, _, _ = self._motion.state(t0)
        # meshes of the frame's middle: a rotor torn off in the second half shows from the next frame
        pos1, q1, active, mesh = self._motion.state(t1, mesh_time=0.5 * (t0 + t1))
        idx = slice(None) if active.all() else np.nonzero(active)[0]  # no gather in the common case
        ob = self._objects
        return {
            "object": ob.object_id[idx], "pos0": pos0[idx], "pos1": pos1[idx], "rot0": q0[idx], "rot1": q1[idx],
            "scale": ob.span_m[idx], "mesh": mesh[idx], "mesh_phases": ob.mesh_phases[idx],
            "flap_phase0": np.mod(ob.flap_phase0[idx] + ob.flap_hz[idx] * t0, 1.0), "flap_hz": ob.flap_hz[idx],
            "reflectivity": ob.reflectivity[idx],
        }

    def render(self, index: int, *, raw: bool = False):
        """Casts frame ``index``; returns its `Frame`, or with ``raw`` a dict of every beam.

        The raw dict holds per sub-ray (beams · beam_samples rows): origins, directions, times
        (after the frame start), hit_t, hit_object (object id, -1 clutter, -2 nothing), hit_cos,
        hit_reflectivity; and per beam: beam_times, probability, returned, points,
        reflectivity, truth.
        """
        if not 0 <= index < self.frame_count:
            raise InputError(f"frame index: must be in [0, {self.frame_count}), got {index}")
        caster = self._get_caster()
        wp, k, s = caster.wp, caster.kernels, self.sensor
        t0 = index * self.frame_period_s
        n_beams, k_sub = s.beams_per_frame, s.beam_samples
        rays = caster.rays(n_beams * k_sub)
        two_pi = 2 * math.pi
        wa, wb = two_pi * s.prism_hz[0], two_pi * s.prism_hz[1]
        if s.model != "rosette18":  # the other scan patterns are generated on the host
            from liswarm.sim.scan_patterns import fill_rays

            fill_rays(s, rays, t0=t0, beams=n_beams, samples=k_sub, seed=_stream_seed(self.seed, index, 1))
        else:
            wp.launch(
                k.generate_rosette_beams, dim=n_beams * k_sub,
                inputs=[wp.vec3(*s.position), wp.mat33(*s.rotation.ravel()), 1.0 / s.points_per_s,
                        math.fmod(wa * t0, two_pi), math.fmod(wb * t0, two_pi), wa, wb,
                        math.radians(s.fov_deg) / 4.0, s.beam_divergence_mrad * 1e-3 / 2.0, k_sub,
                        _stream_seed(self.seed, index, 1)],
                outputs=[rays["origins"], rays["directions"], rays["times"]], device=caster.device,
            )
        caster.set_items(self._items(t0, t0 + self.frame_period_s))
        caster.cast(rays, frame_duration_s=self.frame_period_s, max_range_m=s.max_range_m)
        wp.launch(
            k.model_returns, dim=n_beams,
            inputs=[rays["origins"], rays["directions"], rays["hit_t"], rays["hit_object"], rays["hit_cos"],
                    rays["hit_reflectivity"], k_sub, s.reference_range_m, s.detection_steepness, s.max_range_m,
                    s.range_noise_m, s.false_return_rate, _stream_seed(self.seed, index, 2)],
            outputs=[rays["points"][:n_beams], rays["reflectivity"][:n_beams], rays["truth"][:n_beams],
                     rays["probability"][:n_beams], rays["returned"][:n_beams]],
            device=caster.device,
        )
        beam_keys = ("points", "reflectivity", "truth", "probability", "returned")
        if raw:
            out = {name: arr.numpy().copy() for name, arr in rays.items() if name not in beam_keys}
            out.update({name: rays[name][:n_beams].numpy().copy() for name in beam_keys})
            out["beam_times"] = out["times"][::k_sub].copy()
            return out
        keep = rays["returned"][:n_beams].numpy().astype(bool)
        truth = rays["truth"][:n_beams].numpy()[keep]
        n = self._objects.count
        self._counts[index] = np.bincount(truth[truth >= 0], minlength=n)[:n] if n else np.zeros(0, np.int64)
        return Frame(
            points=np.ascontiguousarray(rays["points"][:n_beams].numpy()[keep], dtype=np.float32),
            reflectivity=np.ascontiguousarray(rays["reflectivity"][:n_beams].numpy()[keep]),
            offset_s=np.ascontiguousarray(rays["times"].numpy()[::k_sub][keep]),
            time_s=float(t0),
            index=int(index),
            truth=np.ascontiguousarray(truth, dtype=np.int32),
            source="simulation",
        )

    def frame(self, index: int) -> Frame:
        """Frame ``index`` (same seed, same frame: identical output)."""
        return self.render(index)

    def frames(self, *, start: int = 0, stop: int | None = None) -> Iterator[Frame]:
        """Yields frames ``start``..``stop``-1 (default: all), cast one at a time."""
        stop = self.frame_count if stop is None else min(stop, self.frame_count)
        for i in range(start, stop):
            yield self.render(i)


def sensor_in_view(sensor: SensorConfig, positions) -> np.ndarray:
    """Whether each position [n, 3] [m] lies in the sensor's field of view and within max range."""
    if sensor.model != "rosette18":
        from liswarm.sim.scan_patterns import in_view

        return in_view(sensor, positions)
    rel = np.asarray(positions, dtype=np.float64).reshape(-1, 3) - np.asarray(sensor.position)
    rng = np.linalg.norm(rel, axis=1)
    cos = (rel @ sensor.rotation[:, 0]) / np.maximum(rng, 1e-9)
    return (cos >= math.cos(math.radians(sensor.fov_deg / 2))) & (rng <= sensor.max_range_m)


def _sensor_axes(sensor: SensorConfig):
    yaw = math.radians(sensor.yaw_deg)
    fwd = np.array([math.cos(yaw), math.sin(yaw), 0.0])
    right = np.array([math.sin(yaw), -math.cos(yaw), 0.0])
    return fwd, right


def simulate(config: ScenarioConfig | None = None, *, device=None) -> Simulation:
    """Builds the scenario (show plan, birds, faults, clutter); frames render lazily.

    Args:
        config: the scenario; None = defaults (500 drones, 10 birds, 10 s).
        device: Warp device for the ray casting ("cpu", "cuda:0", None = default).

    Raises:
        InputError: for bad parameters (raised when the config is built) or an unknown device.
    """
    from liswarm.sim.clutter import build_clutter
    from liswarm.sim.faults import plan_faults
    from liswarm.sim.scene import Motion, ObjectTable, bird_flocks, bird_table, drone_table
    from liswarm.sim.show import ShowPlan

    config = ScenarioConfig() if config is None else config
    if not isinstance(config, ScenarioConfig):
        raise InputError(f"config: expected a ScenarioConfig, got {type(config).__name__}")
    from liswarm.device import resolve_device

    resolve_device(device)  # fail early on a bad device name
    s = config.sensor
    streams = [np.random.default_rng(np.random.SeedSequence([config.seed, k])) for k in range(6)]
    clutter = build_clutter(s, streams[0]) if config.clutter else None
    ground = clutter.ground.height if clutter is not None else (lambda x, y: np.zeros_like(np.asarray(x, float)))
    fwd, right = _sensor_axes(s)
    dist = 0.5 * (config.distance_m[0] + config.distance_m[1])
    pitch = math.radians(s.pitch_deg)
    centre = np.asarray(s.position) + fwd * dist
    centre[2] = max(s.position[2] + dist * math.tan(pitch), 15.0)
    lib = _library()
    plan = None
    tables = []
    if config.drones:
        plan = ShowPlan(formations=config.formations, drones=config.drones, seconds=config.seconds, centre=centre,
                        axes=np.stack([right, [0.0, 0.0, 1.0], fwd]), spacing_m=config.spacing_m,
                        replicate_to=config.replicate_to)
        tables.append(drone_table(plan.drone_count, streams[1], lib))
    d = plan.drone_count if plan is not None else 0
    birds = bird_table(config.birds, streams[2], lib, first_id=d)
    tables.append(birds)
    flocks = bird_flocks(config.birds, streams[3], s, seconds=config.seconds)
    flocks.index = flocks.index + d
    drones = tables[0] if d else None
    faults = []
    if config.faults and d:
        faults = plan_faults(config.faults, plan, seconds=config.seconds, rng=streams[4],
                             in_view=lambda p: sensor_in_view(s, p),
                             ground_height=ground, first_debris_id=d + config.birds, spans=drones.span_m,
                             yaws=drones.yaw)
    debris = [f for f in faults if f.kind == "propeller"]
    if debris:
        from liswarm.sim.scene import object_table

        tables.append(object_table("debris", len(debris), first_id=d + config.birds,
                             span=drones.span_m[[f.drone for f in debris]], refl=np.full(len(debris), 50.0),
                             mesh=lib.debris, yaw=drones.yaw[[f.drone for f in debris]],
                             species=np.full(len(debris), "rotor")))
    objects = ObjectTable.concat(tables)
    missing = {lib.drone[(m, False)]: lib.drone[(m, True)] for m in ("x-frame", "compact")}
    motion = Motion(objects, plan=plan, faults=faults, linear=[flocks] if config.birds else [],
                    missing_rotor_mesh=missing)
    return Simulation(sensor=s, seconds=config.seconds, seed=config.seed, objects=objects, motion=motion, plan=plan,
                      faults=faults, clutter=clutter, device=device, config=config)


def simulate_targets(targets, *, seconds: float, sensor: SensorConfig | None = None, seed: int = 0,
                     clutter: bool = False, device=None) -> Simulation:
    """Single objects on straight lines (training data at chosen ranges and speeds).

    Args:
        targets: TargetSpec list; object i is targets[i].
        seconds: duration [s].
        sensor: the LiDAR (default SensorConfig()).
        seed: seed of the frames and of any reflectivity drawn.
        clutter: add the static clutter scene.
        device: Warp device.
    """
    from liswarm.sim.clutter import build_clutter
    from liswarm.sim.config import _number
    from liswarm.sim.scene import LinearGroup, Motion, ObjectTable, bird_table, drone_table

    sensor = SensorConfig() if sensor is None else sensor
    seconds = _number("simulate_targets.seconds", seconds, low=0.0, low_open=True)
    seed = _number("simulate_targets.seed", seed, low=0, integer=True)
    targets = list(targets)
    for t in targets:
        if not isinstance(t, TargetSpec):
            raise InputError(f"targets: expected TargetSpec items, got {type(t).__name__}")
    rng = np.random.default_rng(np.random.SeedSequence([seed, 99]))
    lib = _library()
    tables = []
    for i, t in enumerate(targets):
        refl = None if t.reflectivity is None else [t.reflectivity]
        if t.kind == "drone":
            tables.append(drone_table(1, rng, lib, first_id=i, spans=[t.span_m], reflectivity=refl))
        else:
            sp = _species_for_span(t.span_m)
            tables.append(bird_table(1, rng, lib, first_id=i, species_index=[sp], spans=[t.span_m], reflectivity=refl))
    objects = ObjectTable.concat(tables) if tables else drone_table(0, rng, lib)
    n = len(targets)
    group = LinearGroup(index=np.arange(n), p0=np.array([t.position for t in targets], dtype=np.float64).reshape(n, 3),
                        v=np.array([t.velocity for t in targets], dtype=np.float64).reshape(n, 3),
                        wander_m=np.zeros((n, 3)), wander_hz=np.zeros(n), wander_phase=np.zeros((n, 3)))
    motion = Motion(objects, linear=[group] if n else [])
    scene = build_clutter(sensor, np.random.default_rng(np.random.SeedSequence([seed, 0]))) if clutter else None
    return Simulation(sensor=sensor, seconds=seconds, seed=seed, objects=objects, motion=motion, clutter=scene,
                      device=device)


def _species_for_span(span: float) -> int:
    from liswarm.sim.meshes import BIRD_SPECIES

    mids = [0.5 * (sp.span_m[0] + sp.span_m[1]) for sp in BIRD_SPECIES]
    return int(np.argmin([abs(span - m) for m in mids]))
