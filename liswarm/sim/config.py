"""Simulator parameters: the sensor, the scenario and single targets (validated on creation)."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

from liswarm.checks import number as _number
from liswarm.checks import numbers
from liswarm.errors import InputError
from liswarm.geometry import sensor_rotation

__all__ = ["FAULT_KINDS", "FORMATIONS", "ScenarioConfig", "SensorConfig", "TargetSpec"]

FORMATIONS = ("grid", "sphere", "ring", "helix", "letters")
FAULT_KINDS = ("fall", "drift", "freeze", "propeller")
TARGET_KINDS = ("drone", "bird")


def _vec3(where: str, value) -> tuple[float, float, float]:
    return numbers(where, value, length=3)


@dataclass
class SensorConfig:
    """A Livox-like solid-state LiDAR with a rosette (Risley-prism) scan.

    Attributes:
        fov_deg: full cone angle of the circular field of view [deg].
        points_per_s: beams fired per second (each gets its own time).
        frame_rate_hz: frames per second; a frame holds points_per_s / frame_rate_hz beams.
        max_range_m: hard range cap [m]; nothing returns from beyond it.
        reference_range_m: range [m] at which a reflectivity-100 target at normal incidence
            returns half of the beams that hit it; the signal falls as reflectivity·cosθ/r².
        detection_steepness: exponent k of the detection curve P = S^k / (1 + S^k).
        range_noise_m: standard deviation of the range noise [m].
        beam_divergence_mrad: full divergence angle of a beam [mrad]. A beam is cast as
            ``beam_samples`` sub-rays over its footprint; it returns the closest hit, with the
            energy scaled by the share of the footprint on that object (so a beam wider than a
            far drone still sees it, weakly).
        beam_samples: sub-rays per beam (1 = a single ray jittered within the divergence).
        false_return_rate: probability that a beam returns a spurious point (dust, electronics).
        prism_hz: rotation rates of the two prisms [Hz]; incommensurate rates keep the rosette
            non-repetitive across frames.
        position: sensor origin in the world [m].
        yaw_deg: heading of the boresight, counter-clockwise from +x [deg].
        pitch_deg: tilt of the boresight above the horizon [deg]; the default puts a show
            150-220 m away at 10-70 m altitude in view, with the tops of clutter below it.
        roll_deg: roll about the boresight [deg].
        model: scan pattern by name (liswarm.sim.scan_patterns.PATTERNS: rosette18, avia, tele15,
            mid360); only rosette18 uses fov_deg and prism_hz as its scan. Build another model with
            ``scan_patterns.sensor_for(name)`` to get its datasheet optics.
    """

    fov_deg: float = 18.0
    points_per_s: int = 240_000
    frame_rate_hz: float = 10.0
    max_range_m: float = 300.0
    reference_range_m: float = 550.0
    detection_steepness: float = 3.0
    range_noise_m: float = 0.02
    beam_divergence_mrad: float = 2.0
    beam_samples: int = 4
    false_return_rate: float = 2.0e-4
    prism_hz: tuple[float, float] = (231.3, -167.9)
    position: tuple[float, float, float] = (0.0, 0.0, 1.5)
    yaw_deg: float = 0.0
    pitch_deg: float = 12.0
    roll_deg: float = 0.0
    model: str = "rosette18"

    def __post_init__(self):
        w = "SensorConfig"
        from liswarm.sim.scan_patterns import PATTERNS

        if not isinstance(self.model, str) or self.model not in PATTERNS:
            raise InputError(f"{w}.model: unknown sensor model {self.model!r} (valid: {', '.join(PATTERNS)})")
        self.fov_deg = _number(f"{w}.fov_deg", self.fov_deg, low=0.0, high=120.0, low_open=True)
        self.points_per_s = _number(f"{w}.points_per_s", self.points_per_s, low=1, integer=True)
        self.frame_rate_hz = _number(f"{w}.frame_rate_hz", self.frame_rate_hz, low=0.0, low_open=True)
        if self.points_per_s / self.frame_rate_hz < 1:
            raise InputError(f"{w}.points_per_s: {self.points_per_s} gives no beam per frame at "
                             f"{self.frame_rate_hz} Hz")
        self.max_range_m = _number(f"{w}.max_range_m", self.max_range_m, low=0.0, low_open=True)
        self.reference_range_m = _number(f"{w}.reference_range_m", self.reference_range_m, low=0.0, low_open=True)
        self.detection_steepness = _number(f"{w}.detection_steepness", self.detection_steepness, low=0.0, low_open=True)
        self.range_noise_m = _number(f"{w}.range_noise_m", self.range_noise_m, low=0.0)
        self.beam_divergence_mrad = _number(f"{w}.beam_divergence_mrad", self.beam_divergence_mrad, low=0.0)
        self.beam_samples = _number(f"{w}.beam_samples", self.beam_samples, low=1, high=64, integer=True)
        self.false_return_rate = _number(f"{w}.false_return_rate", self.false_return_rate, low=0.0, high=1.0)
        hz = tuple(self.prism_hz) if isinstance(self.prism_hz, (list, tuple)) else ()
        if len(hz) != 2:
            raise InputError(f"{w}.prism_hz: expected 2 rates, got {self.prism_hz!r}")
        self.prism_hz = (_number(f"{w}.prism_hz[0]", hz[0]), _number(f"{w}.prism_hz[1]", hz[1]))
        if self.prism_hz[0] == self.prism_hz[1]:
            raise InputError(f"{w}.prism_hz: the two rates must differ, got {self.prism_hz!r}")
        self.position = _vec3(f"{w}.position", self.position)
        for name in ("yaw_deg", "pitch_deg", "roll_deg"):
            setattr(self, name, _number(f"{w}.{name}", getattr(self, name)))

    def config_section(self):
        """This sensor as the pipeline config's ``[sensor]`` section (`liswarm.config.SensorConfig`):
        the simulator's rosette pattern and pose, on the simulation's clock."""
        from liswarm.config import SensorConfig as SensorSection

        return SensorSection(model="rosette18", position=self.position, yaw_deg=self.yaw_deg,
                             pitch_deg=self.pitch_deg, roll_deg=self.roll_deg, clock_offset_s=0.0)

    @property
    def beams_per_frame(self) -> int:
        return int(round(self.points_per_s / self.frame_rate_hz))

    @property
    def rotation(self) -> np.ndarray:
        """Sensor-to-world rotation [3, 3]: boresight +x, then roll, pitch (up) and yaw."""
        return sensor_rotation(self.yaw_deg, self.pitch_deg, self.roll_deg)


@dataclass
class ScenarioConfig:
    """A drone show seen by one sensor.

    Attributes:
        drones: drones in the show (0 allowed: birds and clutter only).
        birds: birds, in flocks that cross the field of view.
        seconds: duration [s]; frames = ceil(seconds · frame rate).
        seed: seed of every random choice; the same seed gives the same output.
        distance_m: (near, far) range of the show from the sensor [m].
        formations: formations flown in order, with transitions between them.
        faults: faults to inject, either a count per kind ({"fall": 1, ...}) or a list of kinds;
            ignored when there are no drones.
        replicate_to: paper's replication mode: the ``drones``-drone show is copied in space
            (1.85 m between neighbouring copies) until it has this many drones; None = off.
        clutter: ground relief, trees, buildings and poles.
        spacing_m: smallest distance between drones in a formation [m].
        sensor: the LiDAR.
    """

    drones: int = 500
    birds: int = 10
    seconds: float = 10.0
    seed: int = 0
    distance_m: tuple[float, float] = (150.0, 220.0)
    formations: tuple[str, ...] = FORMATIONS
    faults: dict | tuple | list = field(default_factory=lambda: {"fall": 1, "drift": 1, "freeze": 1, "propeller": 1})
    replicate_to: int | None = None
    clutter: bool = True
    spacing_m: float = 1.85
    sensor: SensorConfig = field(default_factory=SensorConfig)

    def __post_init__(self):
        w = "ScenarioConfig"
        self.drones = _number(f"{w}.drones", self.drones, low=0, integer=True)
        self.birds = _number(f"{w}.birds", self.birds, low=0, integer=True)
        self.seconds = _number(f"{w}.seconds", self.seconds, low=0.0, low_open=True)
        self.seed = _number(f"{w}.seed", self.seed, low=0, integer=True)
        d = tuple(self.distance_m) if isinstance(self.distance_m, (list, tuple)) else ()
        if len(d) != 2:
            raise InputError(f"{w}.distance_m: expected (near, far), got {self.distance_m!r}")
        d = (_number(f"{w}.distance_m[0]", d[0], low=1.0), _number(f"{w}.distance_m[1]", d[1], low=1.0))
        if d[1] < d[0]:
            raise InputError(f"{w}.distance_m: near must not exceed far, got {d!r}")
        self.distance_m = d
        forms = (self.formations,) if isinstance(self.formations, str) else tuple(self.formations)
        if not forms:
            raise InputError(f"{w}.formations: needs at least one formation")
        for name in forms:
            if name not in FORMATIONS:
                raise InputError(f"{w}.formations: unknown formation {name!r} (valid: {', '.join(FORMATIONS)})")
        self.formations = forms
        self.faults = self._fault_counts(self.faults)
        if self.drones == 0:
            self.faults = {}  # a show without drones has nothing to fail (the defaults ask for 4 faults)
        if sum(self.faults.values()) > self.drones:
            raise InputError(f"{w}.faults: {sum(self.faults.values())} faults but only {self.drones} drones")
        if self.replicate_to is not None:
            self.replicate_to = _number(f"{w}.replicate_to", self.replicate_to, low=0, integer=True)
            if self.replicate_to < self.drones or self.drones == 0:
                raise InputError(f"{w}.replicate_to: must be >= drones ({self.drones}) and drones > 0, "
                                 f"got {self.replicate_to}")
        if not isinstance(self.clutter, bool):
            raise InputError(f"{w}.clutter: expected true/false, got {self.clutter!r}")
        self.spacing_m = _number(f"{w}.spacing_m", self.spacing_m, low=0.0, low_open=True)
        if not isinstance(self.sensor, SensorConfig):
            raise InputError(f"{w}.sensor: expected a SensorConfig, got {type(self.sensor).__name__}")

    @staticmethod
    def _fault_counts(faults) -> dict[str, int]:
        where = "ScenarioConfig.faults"
        if faults is None:
            return {}
        if isinstance(faults, str):
            faults = [faults]
        if isinstance(faults, dict):
            items = list(faults.items())
        elif isinstance(faults, (list, tuple)):
            items = []
            for kind in faults:
                items.append((kind, 1))
        else:
            raise InputError(f"{where}: expected a dict of counts or a list of kinds, got {faults!r}")
        counts: dict[str, int] = {}
        for kind, count in items:
            if kind not in FAULT_KINDS:
                raise InputError(f"{where}: unknown fault kind {kind!r} (valid: {', '.join(FAULT_KINDS)})")
            counts[kind] = counts.get(kind, 0) + _number(f"{where}.{kind}", count, low=0, integer=True)
        return {k: v for k, v in counts.items() if v > 0}

    @classmethod
    def from_dict(cls, data: dict, *, source: str = "scenario") -> ScenarioConfig:
        """A scenario from a dict such as scenario.toml's ``[scenario]`` table (unknown keys are errors)."""
        if not isinstance(data, dict):
            raise InputError(f"{source}: expected a table, got {type(data).__name__}")
        fields = {f.name for f in dataclasses.fields(cls)}
        kwargs = {}
        for key, value in data.items():
            if key not in fields:
                raise InputError(f"{source}: unknown key {key!r} (valid: {', '.join(sorted(fields))})")
            kwargs[key] = value
        sensor = kwargs.get("sensor", {})
        if isinstance(sensor, dict):
            sfields = {f.name for f in dataclasses.fields(SensorConfig)}
            for key in sensor:
                if key not in sfields:
                    raise InputError(f"{source}: unknown key sensor.{key!r} (valid: {', '.join(sorted(sfields))})")
            kwargs["sensor"] = SensorConfig(**sensor)
        return cls(**kwargs)

    @classmethod
    def load(cls, path) -> ScenarioConfig:
        """The ``[scenario]`` table of a TOML file (e.g. a recording's scenario.toml)."""
        from liswarm.config import read_toml

        data = read_toml(path, what="scenario")
        return cls.from_dict(data.get("scenario", data), source=str(path))

    @property
    def drone_count(self) -> int:
        """Drones after replication."""
        return self.replicate_to if self.replicate_to is not None else self.drones

    @property
    def frame_count(self) -> int:
        return max(1, int(math.ceil(self.seconds * self.sensor.frame_rate_hz - 1e-9)))


@dataclass
class TargetSpec:
    """One object on a straight line, for training data at a chosen range and speed.

    Attributes:
        kind: "drone" or "bird".
        span_m: size across [m] (drones 0.25-0.6, birds 0.2-1.5 are realistic).
        position: position at t = 0 [m], shape (3,).
        velocity: constant velocity [m/s], shape (3,).
        reflectivity: mean reflectivity (Livox 0-255); None draws one from the kind's distribution.
    """

    kind: str = "drone"
    span_m: float = 0.4
    position: tuple[float, float, float] = (100.0, 0.0, 22.0)
    velocity: tuple[float, float, float] = (0.0, 0.0, 0.0)
    reflectivity: float | None = None

    def __post_init__(self):
        w = "TargetSpec"
        if self.kind not in TARGET_KINDS:
            raise InputError(f"{w}.kind: unknown kind {self.kind!r} (valid: {', '.join(TARGET_KINDS)})")
        self.span_m = _number(f"{w}.span_m", self.span_m, low=0.0, high=20.0, low_open=True)
        self.position = _vec3(f"{w}.position", self.position)
        self.velocity = _vec3(f"{w}.velocity", self.velocity)
        if self.reflectivity is not None:
            self.reflectivity = _number(f"{w}.reflectivity", self.reflectivity, low=0.0, high=255.0)
