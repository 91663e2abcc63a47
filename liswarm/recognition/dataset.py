"""Labelled cluster samples from simulated scenes (training and evaluation).

Each scene holds a few drones and birds on straight lines (`liswarm.sim.simulate_targets`) at
ranges 5-300 m, speeds 0-20 m/s, every drone size (0.25-0.6 m) and bird size (0.2-1.5 m). Every
frame's points are segmented into objects by the simulator's truth ids (``segment="truth"``) or
by `liswarm.dbscan` (``segment="dbscan"``, each cluster labelled by its majority truth id, as the
pipeline would see it), then fed to the real `Accumulator` once per frame count (1, 3, 5, 10).

With ``show_every = k`` every k-th scene is a small drone show instead (`liswarm.sim.simulate`:
formations of drones 1.85 m apart, hovering and moving together, flocks of birds crossing, at
30-220 m): the pipeline's main use. Each is a 1.5 s window at a random time of a 20-40 s show, so
it may hold any formation or transition. Without shows a training run learns cues of lone targets
that do not hold in a formation; and show scenes cut from a show's start (as first written) only
ever held its first formation: weights trained so labelled 98 % of a 3 s show's drones right but
63 % over the demo's 30 s (its later formations), and cost the demo 0.17 of MOTA. The shipped
weights use a show every 6th scene.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from liswarm.recognition.samples import ClusterSamples

__all__ = ["Dataset", "FRAME_COUNTS", "VoxelDownsample", "build_dataset", "cluster_owners", "draw_targets"]

FRAME_COUNTS = (1, 3, 5, 10)
DRONE_SPAN_M = (0.25, 0.6)
BIRD_SPAN_M = (0.2, 1.5)
MIN_RANGE_M = 3.0  # no path comes closer to the sensor than this


@dataclass
class Dataset:
    """Samples with their truth.

    Attributes:
        samples: `ClusterSamples` (host numpy points).
        label: int64 [S], 0 drone, 1 bird.
        speed: float32 [S], true speed [m/s].
        span: float32 [S], true size [m].
        scene: int32 [S], scene index (samples of one scene are correlated).
        frames_wanted: int32 [S], frame count asked of the accumulator (1, 3, 5, 10); fewer
            are used when the object was missed in a frame (``samples.frames``).
        reflectivity: float32 [S], the object's true mean reflectivity (Livox 0-255), or None;
            for analysis only (what an observer knowing it could do), never a model input.
        family: str [S], airframe family (`liswarm.sim.airframes.FAMILIES`; the default world's
            drones are "quad", its birds "bird_flap"), or None.
        sensor: str [S], the scan pattern that saw the sample, or None.
    """

    samples: ClusterSamples
    label: np.ndarray
    speed: np.ndarray
    span: np.ndarray
    scene: np.ndarray
    frames_wanted: np.ndarray
    reflectivity: np.ndarray | None = None
    family: np.ndarray | None = None
    sensor: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.label)

    def subset(self, index) -> Dataset:
        return Dataset(
            self.samples.subset(index), self.label[index], self.speed[index], self.span[index], self.scene[index],
            self.frames_wanted[index],
            *(None if a is None else a[index] for a in (self.reflectivity, self.family, self.sensor)),
        )

    @staticmethod
    def concatenate(parts: list[Dataset]) -> Dataset:
        cat = np.concatenate
        return Dataset(
            ClusterSamples.concatenate([p.samples for p in parts]), cat([p.label for p in parts]),
            cat([p.speed for p in parts]), cat([p.span for p in parts]), cat([p.scene for p in parts]),
            cat([p.frames_wanted for p in parts]),
            *(None if any(getattr(p, f) is None for p in parts) else cat([getattr(p, f) for p in parts])
              for f in ("reflectivity", "family", "sensor")),
        )


def _in_view(sensor, p: np.ndarray, half_angle: float) -> bool:
    d = np.asarray(p) - np.asarray(sensor.position)
    axis = sensor.rotation[:, 0]
    return float(d @ axis) / max(np.linalg.norm(d), 1e-9) > np.cos(half_angle)


def _closest(a: np.ndarray, b: np.ndarray, p: np.ndarray) -> float:
    """Distance from ``p`` to the segment a-b [m]."""
    ab = b - a
    t = float(np.clip((p - a) @ ab / max(float(ab @ ab), 1e-12), 0.0, 1.0))
    return float(np.linalg.norm(a + t * ab - p))


def draw_targets(rng: np.random.Generator, sensor, count: int, *, seconds: float,
                 ranges=(5.0, 300.0), speeds=(0.0, 20.0)):
    """``count`` random `TargetSpec`s that stay in the field of view for ``seconds``.

    Directions are spread over the field of view so targets rarely occlude each other; a
    velocity that would leave the view is redrawn, falling back to one along the line of sight
    that keeps the target at ``mid``'s range or farther (never through the sensor).
    """
    from liswarm.sim import TargetSpec

    half = np.radians(sensor.fov_deg / 2) * 0.8
    R = sensor.rotation
    origin = np.asarray(sensor.position)
    out = []
    for i in range(count):
        kind = "drone" if rng.random() < 0.5 else "bird"
        span = rng.uniform(*(DRONE_SPAN_M if kind == "drone" else BIRD_SPAN_M))
        if rng.random() < 0.5:
            r = float(np.exp(rng.uniform(np.log(ranges[0]), np.log(ranges[1]))))
        else:
            r = rng.uniform(*ranges)
        # directions on a ring around the boresight, one sector per target
        ang = rng.uniform(0.15, 0.7) * half
        phi = 2 * np.pi * (i + rng.uniform(0.2, 0.8)) / count
        local = np.array([np.cos(ang), np.sin(ang) * np.cos(phi), np.sin(ang) * np.sin(phi)])
        mid = origin + r * (R @ local)
        speed = 0.0 if rng.random() < 0.15 else rng.uniform(*speeds)
        los = (mid - origin) / np.linalg.norm(mid - origin)
        sign = rng.choice([-1.0, 1.0])
        v, start = None, None
        for _ in range(20):
            d = rng.normal(size=3)
            d[2] *= 0.3  # mostly horizontal flight
            cand = d / np.linalg.norm(d) * speed
            a, b = mid - cand * seconds / 2, mid + cand * seconds / 2
            if _in_view(sensor, a, half) and _in_view(sensor, b, half) and _closest(a, b, origin) >= MIN_RANGE_M:
                v, start = cand, a
                break
        if v is None:
            # along the line of sight, on the far side of ``mid``: a path centred on it would run
            # through the sensor head when the target is near and fast
            v = los * speed * sign
            start = mid if sign > 0 else mid - v * seconds
        out.append(TargetSpec(kind=kind, span_m=float(span), position=tuple(start), velocity=tuple(v)))
    return out


class VoxelDownsample:
    """Frame -> Frame through the pipeline's distance-aware voxel downsampler (`VoxelDownsampler`),
    each kept point carrying the truth id of its nearest input point (data glue, not a stage)."""

    def __init__(self, config=None, *, device="cpu"):
        from liswarm.config import DownsampleConfig
        from liswarm.stages.downsample import VoxelDownsampler

        self.device = device
        self.downsampler = VoxelDownsampler.from_config(config or DownsampleConfig(), device=device)

    def __call__(self, frame):
        import warp as wp
        from scipy.spatial import cKDTree

        from liswarm.frame import Frame

        arr = lambda a, dt: wp.array(a, dtype=dt, device=self.device)  # noqa: E731
        res = self.downsampler.run(arr(frame.points, wp.vec3), arr(frame.reflectivity, wp.float32),
                                   arr(frame.offset_s, wp.float32), frame.point_count)
        pts = res.points.numpy().reshape(-1, 3)
        near = cKDTree(frame.points).query(pts)[1] if len(pts) else np.zeros(0, np.int64)
        return Frame(pts.astype(np.float32), res.reflectivity.numpy().astype(np.float32),
                     res.offset_s.numpy().astype(np.float32),
                     time_s=frame.time_s, index=frame.index, truth=frame.truth[near].astype(np.int32))


def _frame_clusters(frame, segment: str, eps: float):
    """(labels [N] 0..K-1 / -1, object id of each cluster [K]) of one frame."""
    truth = frame.truth
    if segment == "truth":
        present = np.unique(truth[truth >= 0])
        lut = np.full(int(truth.max(initial=-1)) + 2, -1, np.int64)
        lut[present] = np.arange(len(present))
        return lut[truth], present
    from liswarm import dbscan

    labels = np.asarray(dbscan(frame.points, eps, 1)).astype(np.int64)
    return labels, cluster_owners(labels, truth, int(labels.max(initial=-1)) + 1)


def cluster_owners(labels: np.ndarray, truth: np.ndarray, count: int) -> np.ndarray:
    """Object id most of each cluster's points came from (lowest id on a tie; -1: none).

    Args:
        labels: cluster label per point (0..count-1, -1 noise); truth: object id per point (-1 none).
    """
    owner = np.full(count, -1, np.int64)
    for c in range(count):
        t = truth[labels == c]
        t = t[t >= 0]
        if len(t):
            owner[c] = np.bincount(t).argmax()
    return owner


def _target_scene(rng, sensor, count, seconds, ranges, speeds, device):
    """(simulation, kind [ids] 0 drone / 1 bird, speed [ids], span [ids], reflectivity [ids]) of lone targets."""
    from liswarm.sim import simulate_targets

    targets = draw_targets(rng, sensor, count, seconds=seconds, ranges=ranges, speeds=speeds)
    sim = simulate_targets(targets, seconds=seconds, sensor=sensor, seed=int(rng.integers(2**31)), clutter=False,
                           device=device)
    kinds = np.array([1 if t.kind == "bird" else 0 for t in targets])
    spd = np.array([np.linalg.norm(t.velocity) for t in targets], np.float32)
    span = np.array([t.span_m for t in targets], np.float32)
    refl = np.zeros(len(targets), np.float32)
    refl[np.asarray(sim.objects["object_id"], np.int64)] = np.asarray(sim.objects["reflectivity"], np.float32)
    return sim, kinds, spd, span, refl


SHOW_DRONES, SHOW_BIRDS = 40, 8
SHOW_NEAR_M = (30.0, 180.0)  # the show's near edge is drawn in this band; it spans 40 m
# a show holds each formation for seconds, so a scene from its start sees only the first one:
# the scene is a window at a random time of a show this long, which flies every formation
SHOW_LENGTH_S = (20.0, 40.0)


def _show_scene(rng, sensor, seconds, device):
    """The same five arrays for a small drone show (by object id; -1 for debris), and the frames
    of the scene: ``seconds`` from a random time of the show (any formation or transition)."""
    from liswarm.sim import ScenarioConfig, simulate

    near = float(rng.uniform(*SHOW_NEAR_M))
    length = float(rng.uniform(*SHOW_LENGTH_S))
    sim = simulate(ScenarioConfig(drones=SHOW_DRONES, birds=SHOW_BIRDS, seconds=length,
                                  seed=int(rng.integers(2**31)), distance_m=(near, near + 40.0), faults={},
                                  clutter=False, sensor=sensor), device=device)
    window = max(1, int(round(seconds / sim.frame_period_s)))
    start = int(rng.integers(0, max(sim.frame_count - window, 0) + 1))
    t0, t1 = start * sim.frame_period_s, (start + window) * sim.frame_period_s
    objects = sim.objects
    ids = np.asarray(objects["object_id"], np.int64)
    kind_names = np.asarray(objects["kind"])
    size = int(ids.max(initial=-1)) + 1
    kinds = np.full(size, -1)
    kinds[ids] = np.where(kind_names == "drone", 0, np.where(kind_names == "bird", 1, -1))
    span = np.zeros(size, np.float32)
    span[ids] = np.asarray(objects["span_m"], np.float32)
    refl = np.zeros(size, np.float32)
    refl[ids] = np.asarray(objects["reflectivity"], np.float32)
    # mean speed over the scene (formations move, transition and hold)
    spd = np.zeros(size, np.float32)
    spd[ids] = np.linalg.norm(sim.positions_at(ids, t1) - sim.positions_at(ids, t0), axis=1) / (t1 - t0)
    return sim, kinds, spd, span, refl, sim.frames(start=start, stop=start + window)


def _scene(kind, rng, sensor, targets, seconds, ranges, speeds, wide_sensors, device):
    """(kind [ids], speed, span, reflectivity, frames, sensor name, family [ids]) of one scene:
    a small drone show, a wider-world scene or today's lone targets."""
    if kind == "show":
        _, kinds, spd, span, refl, frames = _show_scene(rng, sensor, seconds, device)
    elif kind == "wide":
        from liswarm.recognition.wide_world import SENSORS, wide_scene

        w = wide_scene(rng, targets, seconds, sensors=wide_sensors or SENSORS, device=device)
        return w.kinds, w.speed, w.span, w.reflectivity, w.frames(), w.sensor, w.family
    else:
        sim, kinds, spd, span, refl = _target_scene(rng, sensor, targets, seconds, ranges, speeds, device)
        frames = sim.frames()
    # today's world: quadcopters and flapping birds under the 18° rosette
    return kinds, spd, span, refl, frames, "rosette18", np.where(np.asarray(kinds) == 1, "bird_flap", "quad")


def build_dataset(
    seed: int,
    scenes: int,
    *,
    targets_per_scene: int = 6,
    show_every: int = 0,
    wide_every: int = 0,
    wide_sensors=None,
    seconds: float = 1.5,
    sample_points: int = 64,
    segment: str = "truth",
    eps: float = 0.5,
    motion_compensation: bool = True,
    frame_counts=FRAME_COUNTS,
    ranges=(5.0, 300.0),
    speeds=(0.0, 20.0),
    downsample=None,
    device="cpu",
    progress=None,
) -> Dataset:
    """Simulates ``scenes`` scenes and returns every object's samples at every frame count.

    A sample with k frames is taken at every frame with at least k frames of history.

    Args:
        seed: seed of the scenes (training and evaluation use different seeds).
        scenes: number of scenes.
        show_every: every this many scenes one is a small drone show (0 = none).
        wide_every: every this many scenes (not a show) one is of the wider world
            (`liswarm.recognition.wide_world`, its ``wide_sensors``; 0 = none: today's world).
        downsample: optional callable Frame -> Frame (e.g. `VoxelDownsample`).
        device: Warp device of the ray caster and the accumulator ("cpu", "cuda:0").
        progress: optional wrapper of the scene loop, e.g. `liswarm.progress.progress`.
    """
    from liswarm.sim import SensorConfig

    rng = np.random.default_rng(seed)
    sensor = SensorConfig()
    parts, cols = [], {name: [] for name in _SAMPLE_COLUMNS}
    for s in (range(scenes) if progress is None else progress(range(scenes), total=scenes)):
        kind = "show" if show_every > 0 and s % show_every == show_every - 1 else (
            "wide" if wide_every > 0 and s % wide_every == wide_every - 1 else "targets")
        kinds, spd, span, refl, frames, sensor_name, family = _scene(
            kind, rng, sensor, targets_per_scene, seconds, ranges, speeds, wide_sensors, device)
        _scene_samples(frames, (kinds, spd, span, refl, family), s, sensor_name, parts, cols,
                       frame_counts=frame_counts, motion_compensation=motion_compensation,
                       sample_points=sample_points, segment=segment, eps=eps, downsample=downsample, device=device)
    if not parts:
        raise RuntimeError("build_dataset: the simulated scenes gave no samples")
    samples = ClusterSamples.concatenate(parts)
    c = {name: np.concatenate(rows) for name, rows in cols.items()}
    return Dataset(samples, c["label"].astype(np.int64), c["speed"], c["span"], c["scene"], c["frames_wanted"],
                   c["reflectivity"], c["family"].astype("<U10"), c["sensor"].astype("<U9"))


# per-sample truth columns `_scene_samples` collects (the `Dataset` fields after ``samples``)
_SAMPLE_COLUMNS = ("label", "speed", "span", "scene", "frames_wanted", "reflectivity", "family", "sensor")


def _scene_samples(frames, truth, scene: int, sensor_name: str, parts: list, cols: dict, *, frame_counts,
                   motion_compensation, sample_points, segment, eps, downsample, device) -> None:
    """Accumulates one scene's frames at every frame count in ``frame_counts`` and appends the samples
    of its drones and birds to ``parts`` and their truth to the lists ``cols`` (`_SAMPLE_COLUMNS`).

    Args:
        truth: per object of the scene (kinds, speed [m/s], span [m], reflectivity, family), each [O].
    """
    from liswarm.stages.accumulate import Accumulator
    from liswarm.stages.detect import DetectionResult

    kinds, spd, span, refl, family = truth
    accs = {
        k: Accumulator(range_edges_m=(), frames=(k,), motion_compensation=motion_compensation,
                       sample_points=sample_points, device=device)
        for k in frame_counts
    }
    for f, frame in enumerate(frames):
        if downsample is not None:
            frame = downsample(frame)
        lab, owner = _frame_clusters(frame, segment, eps)
        detection = DetectionResult.from_arrays(frame.points, lab, reflectivity=frame.reflectivity,
                                                offset_s=frame.offset_s, device=device)
        for k, acc in accs.items():
            out = acc.update(detection, frame.time_s)
            if f + 1 < k or len(out) == 0:
                continue
            keep = (owner >= 0) & (owner < len(kinds))
            keep[keep] = kinds[owner[keep]] >= 0  # drones and birds only (no debris)
            if not keep.any():
                continue
            idx = np.flatnonzero(keep)
            parts.append(out.subset(idx))
            obj = owner[idx]
            cols["label"].append(kinds[obj])
            cols["speed"].append(spd[obj])
            cols["span"].append(span[obj])
            cols["reflectivity"].append(refl[obj])
            cols["family"].append(np.asarray(family)[obj])
            cols["sensor"].append(np.full(len(idx), sensor_name))
            cols["scene"].append(np.full(len(idx), scene, np.int32))
            cols["frames_wanted"].append(np.full(len(idx), k, np.int32))
