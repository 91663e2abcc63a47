"""Configuration: one dataclass per stage inside one top `Config`.

Defaults live here in code; a TOML file overrides any of them (``[stage] field = value``);
`write_config` puts the effective config next to every output so a run can be repeated.
Each stage owns its own dataclass below (edit only your stage's block); each checks its values in
``__post_init__`` (`liswarm.checks`), so a bad value fails where it enters, naming ``section.field``.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path

from liswarm.checks import FieldChecks, choice
from liswarm.errors import InputError

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10: the same parser as the tomli package (a dependency there)
    import tomli as tomllib

# names the stages' registries accept (tests/test_config.py checks they agree)
CLUSTER_SPACES = ("metric", "angular")  # liswarm.stages.cluster_space.SPACES
MOTION_MODELS = ("constant_position", "constant_velocity", "constant_acceleration")  # liswarm.tracking.models
COSTS = ("mahalanobis", "euclidean")
# scan pattern models of `SensorConfig.model` (the simulator draws rosette18 only)
SCAN_PATTERNS = ("rosette18", "avia", "tele15", "mid360")
MAX_VOXEL_BANDS = 7  # the downsample kernel's band table

__all__ = [
    "AccumulateConfig",
    "AlertsConfig",
    "ClassifyConfig",
    "ClusterConfig",
    "Config",
    "DownsampleConfig",
    "FaultConfig",
    "PreprocessConfig",
    "RuntimeConfig",
    "SCAN_PATTERNS",
    "SensorConfig",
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

    def __post_init__(self):
        c = FieldChecks(self, "preprocess")
        c.number("reflectivity_min")
        c.number("reflectivity_max", low=self.reflectivity_min)
        for name in ("max_range_m", "ground_distance_m", "ground_max_depth_m"):
            c.number(name, low=0.0, low_open=True)
        neighbours = c.integer("outlier_min_neighbors", low=0)
        c.number("outlier_radius_m", low=0.0, low_open=neighbours > 0)  # counting neighbours needs a radius
        c.flag("ground_enabled")
        c.integer("ground_iterations", low=1)
        c.number("ground_min_inlier_fraction", low=0.0, high=1.0)
        c.number("ground_max_tilt_deg", low=0.0, high=90.0)
        c.integer("ground_sample_points", low=1)
        c.number("height_min_m")
        c.integer("seed", low=0)


@dataclass
class DownsampleConfig:
    """Distance-aware voxel grid (paper §4.1): voxel size is a step function of range."""

    enabled: bool = True
    range_steps_m: tuple[float, ...] = (100.0, 150.0)  # band edges
    voxel_sizes_m: tuple[float, ...] = (0.1, 0.075, 0.05)  # one more than edges: near → far

    def __post_init__(self):
        c = FieldChecks(self, "downsample")
        c.flag("enabled")
        edges = c.numbers("range_steps_m", low=0.0, ascending=True)
        if len(edges) + 1 > MAX_VOXEL_BANDS:
            c.fail("range_steps_m", f"at most {MAX_VOXEL_BANDS - 1} edges, got {len(edges)}")
        c.numbers("voxel_sizes_m", one_more_than="range_steps_m", low=0.0, low_open=True)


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

    def __post_init__(self):
        c = FieldChecks(self, "cluster")
        c.number("eps_m", low=0.0, low_open=True)
        c.integer("min_points", low=1)
        c.choice("space", CLUSTER_SPACES)
        c.number("reference_range_m", low=0.0, low_open=True)
        c.number("max_extent_m", low=0.0, low_open=True)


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

    def __post_init__(self):
        c = FieldChecks(self, "accumulate")
        c.numbers("range_edges_m", low=0.0, ascending=True)
        c.numbers("frames", one_more_than="range_edges_m", low=1, integer=True)
        c.flag("motion_compensation")
        for name in ("gate_m", "gate_growth_mps", "gate_unknown_speed_mps", "gate_max_m"):
            c.number(name, low=0.0)
        c.integer("sample_points", low=1)


@dataclass
class ClassifyConfig:
    """Drone / bird recognition (the PointNet; points per cluster: ``accumulate.sample_points``)."""

    # empty (or "default"): the weights shipped with the package; "near": the shipped fine-tune for near,
    # reflectivity-free targets on any scan pattern (counter-UAV; about 1 point lower on far show drones);
    # or a path to a weights file
    weights: str = ""
    unknown_below_points: int = 3
    # a cluster whose calibrated score (weights' temperature) is below this is "unknown"; 0.0 = off,
    # today's labels exactly (issue 16)
    unknown_below_score: float = 0.0
    # a cluster whose predecessor's label held this many confident frames running keeps it without
    # the network (liswarm/recognition/settled.py); 0 = classify every cluster every frame
    settled_frames: int = 5
    settled_score: float = 0.9  # confident: the label's probability at least this
    settled_recheck_frames: int = 10  # a settled label is classified again every this many frames

    def __post_init__(self):
        c = FieldChecks(self, "classify")
        c.text("weights")
        c.integer("unknown_below_points", low=0)
        c.number("unknown_below_score", low=0.0, high=1.0)
        c.integer("settled_frames", low=0)
        c.number("settled_score", low=0.0, high=1.0)
        c.integer("settled_recheck_frames", low=1)


@dataclass
class TrackConfig:
    """Kalman + Hungarian multi-object tracker."""

    motion_model: str = "constant_velocity"  # constant_position | constant_velocity | constant_acceleration
    cost: str = "mahalanobis"  # mahalanobis (innovation log-likelihood) | euclidean
    gate_m: float = 1.5  # hard gate on the distance to the prediction
    gate_sigma: float = 6.5  # and on the Mahalanobis distance (mahalanobis cost only; 5 lost tracks on outliers)
    confirm_hits: int = 3
    # births weigh evidence over time: confirm_hits detections, each within tentative_max_missed
    # frames of the last (a far drone returns a point every few frames: 3 hits running never came,
    # 150-drone show MOTA 0.53 -> 0.82); a confirmed track coasts max_missed_frames before deletion
    # (its coasted rows are marked measured 0, and the exported table drops its trailing coast)
    max_missed_frames: int = 50
    tentative_max_missed: int = 15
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
    # pair cost above which a detection rather starts a track (0: gate_sigma² + 3·ln(2σ²))
    new_track_cost: float = 0.0
    clutter_extent_m: float = 0.0  # clusters wider than this, and fragments near them, are clutter (0: off)
    clutter_radius_m: float = 4.0  # … fragments within this distance of a wide cluster
    # a track is clutter (liswarm/tracking/clutter.py) when its detections stay in a box this wide …
    clutter_static_m: float = 0.6
    clutter_min_seen_s: float = 2.0  # … for at least this long, with at least …
    clutter_min_detections: int = 4  # … this many detections, most of which (clutter_contact_share) …
    clutter_contact_m: float = 0.6  # … had returns of no detection this close to their box (0: no clutter tracks)
    clutter_contact_share: float = 0.3  # (tree tops: 0.47-0.72 of their detections touch the canopy)
    smoothing_sigma_frames: float = 1.5
    # the largest airframe tracked [m]: clusters whose joint box fits it are one detection
    # (fragments of one drone split just over eps; liswarm/tracking/fragments.py; 0: off)
    airframe_max_m: float = 1.0
    # exported tables: a track starting within link_distance_m of where an ended track's neighbours
    # (or its own velocity) carried it, at most link_max_gap_frames later, continues it (0: off)
    link_max_gap_frames: int = 100
    link_distance_m: float = 0.8
    # with a show plan (liswarm/tracking/plan_tracker.py): each planned drone is one track named after
    # it, its detections found on its slot (identity from the plan, not from motion); off: plan-free
    plan_aided: bool = True
    plan_gate_sigma: float = 4.0  # a detection within this many measurement_noise_m of a slot is on it
    plan_follow_s: float = 1.0  # a drone off its slot (fall, drift, freeze) is followed while seen this recently …
    plan_follow_gate_m: float = 1.0  # … within this of where it would be [m] …
    plan_follow_speed_mps: float = 2.0  # … plus this per second unseen (and a free fall below) [m/s]
    plan_max_missed_frames: int = 50  # a planned drone's track coasts this many frames (it comes back with its id)

    def __post_init__(self):
        c = FieldChecks(self, "track")
        c.choice("motion_model", MOTION_MODELS)
        c.choice("cost", COSTS)
        for name in ("gate_m", "gate_sigma", "measurement_noise_m", "birth_speed_mps", "swarm_velocity_noise_mps"):
            c.number(name, low=0.0, low_open=True)
        c.integer("confirm_hits", low=1)
        for name in ("max_missed_frames", "tentative_max_missed", "swarm_fresh_frames", "cascade_frames"):
            c.integer(name, low=0)
        c.integer("swarm_min_neighbours", low=1)
        for name in ("process_noise", "swarm_radius_m", "swarm_calm_speed_mps", "new_track_cost",
                     "clutter_extent_m", "clutter_radius_m", "smoothing_sigma_frames", "clutter_static_m",
                     "clutter_min_seen_s", "clutter_contact_m"):
            c.number(name, low=0.0)
        c.number("swarm_calm_noise_ratio", low=0.0, high=1.0, low_open=True)
        c.flag("cascade_refresh")
        c.integer("clutter_min_detections", low=1)
        c.integer("link_max_gap_frames", low=0)
        c.number("link_distance_m", low=0.0, low_open=True)
        c.number("airframe_max_m", low=0.0)
        c.number("clutter_contact_share", low=0.0, high=1.0)
        c.flag("plan_aided")
        for name in ("plan_gate_sigma", "plan_follow_gate_m"):
            c.number(name, low=0.0, low_open=True)
        c.number("plan_follow_s", low=0.0)
        c.number("plan_follow_speed_mps", low=0.0)
        c.integer("plan_max_missed_frames", low=0)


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
    noise_m: float | None = None  # position noise of one detection [m]; None: track.measurement_noise_m
    neighbour_radius_m: float = 6.0

    def __post_init__(self):
        c = FieldChecks(self, "faults")
        # unset, the noise follows the tracker's (`Config` resolves it; alone: TrackConfig's default)
        self._noise_follows_track = self.noise_m is None
        if self.noise_m is None:
            self.noise_m = TrackConfig.measurement_noise_m
        for name in ("plan_gate_sigma", "evidence_window_s", "drift_max_speed_mps", "fall_speed_mps",
                     "fall_accel_mps2", "fall_sigma", "fall_window_s", "drift_m", "drift_window_s", "freeze_s",
                     "noise_m"):
            c.number(name, low=0.0, low_open=True)
        for name in ("plan_tie_s", "fall_tolerance_mps", "fall_min_speed_mps", "drift_reclaim_m", "freeze_stop_mps",
                     "freeze_move_mps", "freeze_lag_m", "vanish_shadow_m", "vanish_neighbour_m", "split_radius_m",
                     "split_min_separation_m", "split_window_s", "split_drop_m", "neighbour_radius_m"):
            c.number(name, low=0.0)
        for name in ("plan_tie_hits", "fall_detections", "freeze_detections", "drift_detections",
                     "split_detections", "sustain_frames", "settle_hits"):
            c.integer(name, low=1)
        c.integer("vanish_frames", low=0)
        c.number("vanish_miss_probability", low=0.0, high=1.0)
        c.number("vanish_seen_share", low=0.0, high=1.0)


@dataclass
class RuntimeConfig:
    """Streamed runtime: pinned ring, copy stream, CUDA graph."""

    streamed: bool = True
    ring_size: int = 2
    cuda_graph: bool = True

    def __post_init__(self):
        c = FieldChecks(self, "runtime")
        c.flag("streamed")
        c.integer("ring_size", low=2)
        c.flag("cuda_graph")


@dataclass
class SensorConfig:
    """The LiDAR: its scan pattern, its pose and its clock.

    The pose places the sensor in the world (or show-plan) frame: a point ``p`` of a frame (sensor
    frame: boresight +x, z up) lies at ``R @ p + position`` with ``R = yaw @ pitch @ roll`` (the
    simulator's convention, `liswarm.sim.SensorConfig.rotation`). A `liswarm simulate` folder
    fills this section in (its sensor.toml).

    Attributes:
        model: scan pattern model, one of `SCAN_PATTERNS` ("rosette18": the simulator's 18° rosette).
        position: sensor origin in the world [m], (x, y, z).
        yaw_deg: heading of the boresight, counter-clockwise from +x [deg].
        pitch_deg: tilt of the boresight above the horizon [deg].
        roll_deg: roll about the boresight [deg].
        clock_offset_s: added to the sensor's timestamps to give world (plan) time [s].
    """

    model: str = "rosette18"
    position: tuple[float, float, float] = (0.0, 0.0, 0.0)
    yaw_deg: float = 0.0
    pitch_deg: float = 0.0
    roll_deg: float = 0.0
    clock_offset_s: float = 0.0

    def __post_init__(self):
        c = FieldChecks(self, "sensor")
        c.choice("model", SCAN_PATTERNS)
        c.numbers("position", length=3)
        for name in ("yaw_deg", "pitch_deg", "roll_deg", "clock_offset_s"):
            c.number(name)


@dataclass
class AlertsConfig:
    """Geofence zones and the alerts of ``--alerts`` (`liswarm.live.alerts`).

    In TOML, one ``[[alerts.zones]]`` table a zone: ``name``, ``polygon = [[x, y], ...]`` (world
    frame [m], >= 3 vertices), optional ``z_min`` / ``z_max`` (altitude band [m]).

    Attributes:
        zones: the zones, as tables (checked here by `liswarm.live.alerts.Zone.from_config`).
        classes: track labels that alert ("drone", "bird", "unknown").
        min_score: rows below this label score do not alert.
        debounce_frames: frames a change of side must hold before it counts.
        lost_after_s: a track unseen this long has gone (an exit if it was inside) [s].
    """

    zones: list = field(default_factory=list)
    classes: tuple[str, ...] = ("drone",)
    min_score: float = 0.0
    debounce_frames: int = 2
    lost_after_s: float = 2.0

    def __post_init__(self):
        from liswarm.live.alerts import Zone

        if not isinstance(self.zones, (list, tuple)) or not all(isinstance(z, dict) for z in self.zones):
            raise InputError(f"alerts.zones: expected a list of tables ([[alerts.zones]]), got {self.zones!r}")
        self.zones = [dict(z) for z in self.zones]
        for i, z in enumerate(self.zones):
            unknown = sorted(set(z) - {"name", "polygon", "z_min", "z_max"})
            if unknown:
                raise InputError(f"alerts.zones[{i}]: unknown key {unknown[0]!r} (valid: name, polygon, z_min, z_max)")
            Zone.from_config(z)
        names = [z["name"] for z in self.zones]
        if len(set(names)) != len(names):
            raise InputError(f"alerts.zones: zone names must differ, got {names}")
        c = FieldChecks(self, "alerts")
        if isinstance(self.classes, str) or not isinstance(self.classes, (list, tuple)):
            raise InputError(f"alerts.classes: expected a list of labels, got {self.classes!r}")
        self.classes = tuple(choice("alerts.classes", v, ("drone", "bird", "unknown")) for v in self.classes)
        c.number("min_score", low=0.0, high=1.0)
        c.integer("debounce_frames", low=1)
        c.number("lost_after_s", low=0.0, low_open=True)

    def zone_objects(self) -> list:
        """The zones as `liswarm.live.alerts.Zone` s."""
        from liswarm.live.alerts import Zone

        return [Zone.from_config(z) for z in self.zones]


@dataclass
class Config:
    """Every section; ``faults.noise_m`` left unset follows ``track.measurement_noise_m``.

    Each section checks its own values when made (a bad one is an `InputError` naming
    ``section.field``); `load_config` also refuses unknown and removed keys.
    """

    preprocess: PreprocessConfig = field(default_factory=PreprocessConfig)
    downsample: DownsampleConfig = field(default_factory=DownsampleConfig)
    cluster: ClusterConfig = field(default_factory=ClusterConfig)
    accumulate: AccumulateConfig = field(default_factory=AccumulateConfig)
    classify: ClassifyConfig = field(default_factory=ClassifyConfig)
    track: TrackConfig = field(default_factory=TrackConfig)
    faults: FaultConfig = field(default_factory=FaultConfig)
    runtime: RuntimeConfig = field(default_factory=RuntimeConfig)
    sensor: SensorConfig = field(default_factory=SensorConfig)
    alerts: AlertsConfig = field(default_factory=AlertsConfig)

    def __post_init__(self):
        for f in dataclasses.fields(self):
            value, kind = getattr(self, f.name), _SECTIONS[f.name]
            if not isinstance(value, kind):
                raise InputError(f"config.{f.name}: expected a {kind.__name__}, got {type(value).__name__}")
        if self.faults._noise_follows_track:
            self.faults.noise_m = self.track.measurement_noise_m

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    def with_sensor(self, sensor: SensorConfig | None) -> Config:
        """This config with ``sensor`` (a recording's, e.g. a simulate folder's) as its [sensor]
        section, unless that section was set (differs from the defaults) or ``sensor`` is None."""
        if sensor is None or self.sensor != SensorConfig():
            return self
        return dataclasses.replace(self, sensor=sensor)


_SECTIONS = {
    "preprocess": PreprocessConfig, "downsample": DownsampleConfig, "cluster": ClusterConfig,
    "accumulate": AccumulateConfig, "classify": ClassifyConfig, "track": TrackConfig, "faults": FaultConfig,
    "runtime": RuntimeConfig, "sensor": SensorConfig, "alerts": AlertsConfig,
}
# keys of earlier versions: a config naming one fails with the reason
_REMOVED = {
    "classify.model": "the classifier is always the PointNet (baselines: liswarm eval-classifier)",
    "classify.sample_points": "the network takes accumulate.sample_points points per cluster",
}


def config_from_dict(data: dict, *, source: str = "config") -> Config:
    """A `Config` with the given sections overriding the defaults.

    Raises:
        InputError: an unknown or removed section or key, or a bad value (naming ``source`` and
            ``section.key``).
    """
    sections = {}
    for name, values in data.items():
        if name not in _SECTIONS:
            raise InputError(f"{source}: unknown section [{name}] (valid: {', '.join(_SECTIONS)})")
        if not isinstance(values, dict):
            raise InputError(f"{source}: [{name}] must be a table")
        fields = {f.name for f in dataclasses.fields(_SECTIONS[name])}
        for key in values:
            if f"{name}.{key}" in _REMOVED:
                raise InputError(f"{source}: {name}.{key} was removed ({_REMOVED[f'{name}.{key}']}); delete it")
            if key not in fields:
                raise InputError(f"{source}: unknown key {name}.{key} (valid: {', '.join(sorted(fields))})")
        try:
            sections[name] = _SECTIONS[name](**values)
        except InputError as exc:
            raise InputError(f"{source}: {exc}") from None
    return Config(**sections)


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
