"""Configuration: one dataclass per stage inside one top `Config`.

Defaults live here in code; a TOML file overrides any of them (``[stage] field = value``);
`write_config` puts the effective config next to every output so a run can be repeated.
Each stage owns its own dataclass below (edit only your stage's block).
"""

from __future__ import annotations

import dataclasses
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from liswarm.errors import InputError

__all__ = [
    "AccumulateConfig",
    "ClassifyConfig",
    "ClusterConfig",
    "Config",
    "DownsampleConfig",
    "FaultConfig",
    "PreprocessConfig",
    "RuntimeConfig",
    "TrackConfig",
    "load_config",
    "read_toml",
    "write_config",
]


@dataclass
class PreprocessConfig:
    """Denoise, ground removal and height gate (liswarm/stages/preprocess.py)."""

    reflectivity_min: float = 0.0  # keep points with reflectivity in [min, max]; NaN always kept
    reflectivity_max: float = 255.0
    max_range_m: float = 400.0  # beyond the sensor's useful range: noise
    outlier_radius_m: float = 1.0  # radius outlier removal on a hash grid
    outlier_min_neighbors: int = 0  # neighbours needed within the radius (0 = off: far drones give 1 point)
    ground_enabled: bool = True
    ground_iterations: int = 256  # RANSAC hypotheses, scored in parallel
    ground_distance_m: float = 0.15  # inlier band around the plane
    ground_min_inlier_fraction: float = 0.05  # fewer inliers: no plane found, nothing removed
    ground_max_tilt_deg: float = 10.0  # steeper planes (walls) are not ground hypotheses
    ground_max_depth_m: float = 100.0  # ground passes below the sensor, at most this far (not a drone layer above)
    ground_sample_points: int = 8192  # points scoring each hypothesis (a fixed stride subsample)
    height_min_m: float = 2.0  # keep points at least this far above the fitted ground
    seed: int = 0


@dataclass
class DownsampleConfig:
    """Distance-aware voxel grid (paper §4.1): voxel size is a step function of range."""

    enabled: bool = True
    range_steps_m: tuple[float, ...] = (100.0, 150.0)  # band edges
    voxel_sizes_m: tuple[float, ...] = (0.1, 0.075, 0.05)  # one more than edges: near → far


@dataclass
class ClusterConfig:
    """Exact hash-grid DBSCAN."""

    eps_m: float = 0.5
    min_points: int = 1
    # "metric": eps in metres everywhere; "angular": across the beam eps scales with range
    # (eps·range/reference_range_m), so near drones resolve and far sparse returns join
    space: str = "metric"
    reference_range_m: float = 100.0
    # clusters wider than this are clutter (trees, walls, poles): no drone or bird is that big
    max_extent_m: float = 2.5


@dataclass
class AccumulateConfig:
    """Range-adaptive temporal accumulation ("dark adaptation", paper §3.2.1)."""

    range_edges_m: tuple[float, ...] = (50.0, 100.0, 150.0)
    frames: tuple[int, ...] = (1, 3, 5, 10)  # one more than edges: near → far
    motion_compensation: bool = True  # shift older points by the cluster's estimated velocity
    # a cluster continues the nearest velocity-predicted cluster of the last frames within a gate
    # that grows with the time since that cluster was seen: slowly when its velocity is known, by
    # up to a target's top speed for a first sighting (a fixed 2 m gate broke the chains of fast
    # and of far, intermittently seen targets: 24 % of 10-frame samples at 50-200 m lost frames)
    gate_m: float = 2.0  # one frame on, velocity known [m]
    gate_growth_mps: float = 2.0  # growth with time, velocity known [m/s]
    gate_unknown_speed_mps: float = 20.0  # growth with time, no velocity yet [m/s]
    gate_max_m: float = 6.0
    sample_points: int = 64  # points per cluster in the padded [C, n, 4] output


@dataclass
class ClassifyConfig:
    """Drone / bird recognition."""

    model: str = "pointnet"  # pointnet | knn | svm | random_forest
    weights: str = ""  # empty: the weights shipped with the package
    unknown_below_points: int = 3
    # a cluster whose calibrated score (weights' temperature) is below this is "unknown"; 0.0 = off,
    # today's labels exactly (issue 16)
    unknown_below_score: float = 0.0
    sample_points: int = 64  # points per cluster fed to the network
    # a cluster whose predecessor's label held this many confident frames running keeps it without
    # the network (liswarm/recognition/settled.py); 0 = classify every cluster every frame
    settled_frames: int = 5
    settled_score: float = 0.9  # confident: the label's probability at least this
    settled_recheck_frames: int = 10  # a settled label is classified again every this many frames


@dataclass
class TrackConfig:
    """Kalman + Hungarian multi-object tracker."""

    motion_model: str = "constant_velocity"  # constant_position | constant_velocity | constant_acceleration
    cost: str = "mahalanobis"  # mahalanobis (innovation log-likelihood) | euclidean
    gate_m: float = 1.5  # hard gate on the distance to the prediction
    gate_sigma: float = 6.5  # and on the Mahalanobis distance (mahalanobis cost only; 5 lost tracks on outliers)
    confirm_hits: int = 3
    max_missed_frames: int = 10  # a confirmed track coasts this many frames before deletion
    tentative_max_missed: int = 1  # a tentative one only this many
    process_noise: float = 2.0  # acceleration spectral density [m²/s³]
    measurement_noise_m: float = 0.15  # centroid noise of one detection [m] (few points at 150-220 m)
    birth_speed_mps: float = 5.0  # velocity spread of a new track [m/s]
    swarm_radius_m: float = 0.0  # swarm prior: neighbours' median velocity within this radius (0: off)
    swarm_velocity_noise_mps: float = 1.0  # … is a measurement of a track's velocity with this noise
    swarm_min_neighbours: int = 2  # … when at least this many confirmed neighbours …
    swarm_fresh_frames: int = 5  # … seen in the last this many frames
    swarm_calm_speed_mps: float = 0.0  # neighbours slower than this: process noise scaled down (0: off) …
    swarm_calm_noise_ratio: float = 0.2  # … by their speed / swarm_calm_speed_mps, at least this ratio
    cascade_frames: int = 0  # pair tracks missed fewer frames than this first, then the rest (0: one round)
    cascade_refresh: bool = False  # … the rest after a swarm prior that includes round 1's updates
    new_track_cost: float = 0.0  # pair cost above which a detection rather starts a track (0: gate_sigma² + 3·ln(2σ²))
    clutter_extent_m: float = 0.0  # clusters wider than this, and fragments near them, are clutter (0: off)
    clutter_radius_m: float = 4.0  # … fragments within this distance of a wide cluster
    smoothing_sigma_frames: float = 1.5


@dataclass
class FaultConfig:
    """Fault events: fall, drift, freeze, vanish, split.

    With a show plan every test reads detections (never the filter's coasting predictions)
    against the planned slot of the drone a track follows; without a plan, against the track's
    own motion and its neighbours'.
    """

    # with a plan: which detections are evidence
    plan_gate_sigma: float = 6.0  # a detection within this many noise_m of a planned slot is on it
    plan_tie_hits: int = 2  # consecutive detections on one slot tie a track to that planned drone …
    plan_tie_s: float = 0.3  # … spanning at least this long (a drone crossing another's slot does not stay)
    evidence_window_s: float = 3.0  # off-plan detections are weighed over this past window
    fall_detections: int = 2  # detections off the plan that must fit a fall (one onset, g) …
    fall_tolerance_mps: float = 1.0  # … within plan_gate_sigma·noise_m (across: + this·(time since onset)) [m]
    freeze_detections: int = 2  # … that must sit where the slot was at one onset, while it moved on
    drift_detections: int = 3  # … that must fit a steady drift away from the slot
    drift_max_speed_mps: float = 3.0  # fastest drift fitted (faster is a jump to another object)
    # without a plan (and the speed test of a fall)
    fall_speed_mps: float = 4.0  # downward speed that alone is a fall
    fall_accel_mps2: float = 5.0  # or: a downward acceleration (vs. steady motion) of at least this …
    fall_sigma: float = 5.5  # … fitted to the raw detections at this many standard errors …
    fall_min_speed_mps: float = 1.0  # … while sinking at least this fast
    fall_window_s: float = 0.5  # onsets searched in the last fall_window_s
    drift_m: float = 3.0  # this far off its slot for sustain_frames detections (no plan: beyond its neighbours)
    drift_window_s: float = 3.0  # without plan: moved drift_m more than its neighbours in this time
    drift_reclaim_m: float = 0.0  # with plan: a detection this close to another slot is that drone (0: off)
    freeze_s: float = 3.0  # without plan: stopped this long while neighbours move (or after moving)
    freeze_stop_mps: float = 0.3  # "stopped"
    freeze_move_mps: float = 1.0  # "moving" (plan or neighbours)
    freeze_lag_m: float = 0.6  # with plan: the slot moved at least this far from the frozen drone
    vanish_frames: int = 8  # missed this many frames while its neighbours are seen (0: no vanish events)
    vanish_miss_probability: float = 0.0  # … and (1 - own hit rate)^misses below this (0: off; sparse returns: 1e-3)
    vanish_shadow_m: float = 0.0  # … and no track (slot) this close to its line of sight, nearer (0: off)
    vanish_neighbour_m: float = 2.5  # with plan: slots this close on the image (at its range) are neighbours …
    vanish_seen_share: float = 0.8  # … of which this share must have been seen since it went silent
    split_radius_m: float = 1.5  # a track born this close to a confirmed one may be a part of it
    split_min_separation_m: float = 0.6  # … and is one once it moved this far from it
    split_window_s: float = 1.5  # … within this time of its birth
    split_drop_m: float = 8.0  # with plan: a falling part is followed until it is this far below its drone …
    split_detections: int = 2  # … and needs this many detections
    sustain_frames: int = 2  # a condition must hold this many consecutive frames (detections, with a plan)
    settle_hits: int = 3  # without plan: a track needs this many detections before its motion is judged
    noise_m: float = 0.15  # position noise of one detection [m] (keep = track.measurement_noise_m)
    neighbour_radius_m: float = 6.0


@dataclass
class RuntimeConfig:
    """Streamed runtime: pinned ring, copy stream, CUDA graph."""

    streamed: bool = True
    ring_size: int = 2
    cuda_graph: bool = True


@dataclass
class Config:
    preprocess: PreprocessConfig = field(default_factory=PreprocessConfig)
    downsample: DownsampleConfig = field(default_factory=DownsampleConfig)
    cluster: ClusterConfig = field(default_factory=ClusterConfig)
    accumulate: AccumulateConfig = field(default_factory=AccumulateConfig)
    classify: ClassifyConfig = field(default_factory=ClassifyConfig)
    track: TrackConfig = field(default_factory=TrackConfig)
    faults: FaultConfig = field(default_factory=FaultConfig)
    runtime: RuntimeConfig = field(default_factory=RuntimeConfig)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def _coerce(where: str, default, value):
    """Checks a TOML value against the type of the field's default."""
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise InputError(f"{where}: expected true/false, got {value!r}")
        return value
    if isinstance(default, (int, float)):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise InputError(f"{where}: expected a number, got {value!r}")
        if isinstance(default, int) and not isinstance(value, int):
            raise InputError(f"{where}: expected an integer, got {value!r}")
        return type(default)(value)
    if isinstance(default, str):
        if not isinstance(value, str):
            raise InputError(f"{where}: expected a string, got {value!r}")
        return value
    if isinstance(default, tuple):
        if not isinstance(value, list) or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value):
            raise InputError(f"{where}: expected a list of numbers, got {value!r}")
        kind = type(default[0]) if default else float
        return tuple(kind(v) for v in value)
    return value


def config_from_dict(data: dict, *, source: str = "config") -> Config:
    """A `Config` with the given sections overriding the defaults; unknown keys are errors."""
    config = Config()
    sections = {f.name: f for f in dataclasses.fields(Config)}
    for name, values in data.items():
        if name not in sections:
            raise InputError(f"{source}: unknown section [{name}] (valid: {', '.join(sections)})")
        if not isinstance(values, dict):
            raise InputError(f"{source}: [{name}] must be a table")
        stage = getattr(config, name)
        fields = {f.name for f in dataclasses.fields(stage)}
        for key, value in values.items():
            if key not in fields:
                raise InputError(f"{source}: unknown key {name}.{key} (valid: {', '.join(sorted(fields))})")
            setattr(stage, key, _coerce(f"{source}: {name}.{key}", getattr(stage, key), value))
    return config


def read_toml(path: str | Path, *, what: str = "config") -> dict:
    """The tables of a TOML file; a missing or malformed file is an `InputError` naming it."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: {what} file not found")
    try:
        return tomllib.loads(path.read_text())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: not valid TOML ({exc})") from None


def load_config(path: str | Path | None) -> Config:
    """Defaults, overridden by the TOML file at ``path`` when given.

    ``path`` may also name a preset shipped in liswarm/presets (e.g. "show").
    """
    if path is None or str(path) == "":
        return Config()
    preset = Path(__file__).parent / "presets" / f"{path}.toml"
    if not Path(path).exists() and preset.is_file():
        path = preset
    return config_from_dict(read_toml(path), source=str(path))


def write_config(config, out_dir: str | Path, name: str = "config.toml") -> Path:
    """Writes the effective config (any dataclass of dataclasses, or a dict) as TOML."""
    import tomli_w

    data = config if isinstance(config, dict) else dataclasses.asdict(config)
    path = Path(out_dir) / name
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(tomli_w.dumps(_toml_safe(data)))
    return path


def _toml_safe(value):
    if isinstance(value, dict):
        return {str(k): _toml_safe(v) for k, v in value.items() if v is not None}
    if isinstance(value, (list, tuple)):
        return [_toml_safe(v) for v in value]
    if isinstance(value, Path):
        return str(value)
    if hasattr(value, "item"):  # numpy scalars
        return value.item()
    return value
