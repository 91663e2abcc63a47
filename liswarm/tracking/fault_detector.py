"""What every fault detector shares: the event record, its kinds, the settings and the checks of
the tracker's output (`FaultDetector`), and the geometry both detectors use.

The detectors themselves: `liswarm.tracking.motion_faults.MotionFaultDetector` (no show plan)
and `liswarm.tracking.plan_faults.PlanFaultDetector` (against a show plan); the factory that
picks one is `liswarm.tracking.faults.make_fault_detector`.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from liswarm.config import FaultConfig
from liswarm.errors import InputError
from liswarm.tracking.track_frame import TrackFrame

__all__ = ["FAULT_KINDS", "FaultDetector", "FaultEvent", "quiet_nan_warnings", "shadowed", "unlikely_gap"]

FAULT_KINDS = ("fall", "drift", "freeze", "vanish", "split")
_SETTINGS = frozenset(f.name for f in dataclasses.fields(FaultConfig))


@dataclass(frozen=True)
class FaultEvent:
    """One detected fault.

    Attributes:
        time_s: frame time at which it was reported [s].
        track_id: the track it concerns (for split: the new track, the part).
        kind: "fall" | "drift" | "freeze" | "vanish" | "split".
        x, y, z: the track's position when reported [m].
        detail: one line of evidence (speeds, distances, related track or plan drone).
    """

    time_s: float
    track_id: int
    kind: str
    x: float
    y: float
    z: float
    detail: str = ""


class FaultDetector:
    """Base of the fault detectors: watches tracks frame by frame and raises fault events.

    Args:
        **settings: any `liswarm.config.FaultConfig` field by name (the rest keep their defaults),
            e.g. ``MotionFaultDetector(drift_m=2.0)``; `from_config` takes a whole `FaultConfig`.

    Attributes:
        config: the effective settings (`FaultConfig`).
        events: every event raised so far, in order.
    """

    def __init__(self, **settings):
        unknown = sorted(set(settings) - _SETTINGS)
        if unknown:
            raise InputError(f"faults.{unknown[0]}: unknown setting (valid: {', '.join(sorted(_SETTINGS))})")
        self.config = FaultConfig(**settings)
        self.events: list[FaultEvent] = []

    @classmethod
    def from_config(cls, config: FaultConfig | None = None, **kwargs) -> FaultDetector:
        """A detector with the settings of ``config`` (default: `FaultConfig()`); ``kwargs`` go to
        the constructor (``plan=`` for `PlanFaultDetector`)."""
        settings = dataclasses.asdict(config) if config is not None else {}
        return cls(**kwargs, **settings)

    def update(self, tracks: TrackFrame) -> list[FaultEvent]:
        """Checks one frame of tracks; returns the events raised in it.

        Args:
            tracks: the tracker's output for this frame (`Tracker.step`), at ``tracks.time_s``.
        """
        if not isinstance(tracks, TrackFrame):
            raise InputError(f"faults.update: expected a TrackFrame (Tracker.step), got {type(tracks).__name__}")
        events = self._check(tracks)
        self.events += events
        return events

    def table(self) -> dict[str, np.ndarray]:
        """All events so far as the columns of faults.csv."""
        ev = self.events
        return {
            "time_s": np.array([e.time_s for e in ev], np.float64),
            "track_id": np.array([e.track_id for e in ev], np.int64),
            "kind": np.array([e.kind for e in ev], "<U6"),
            "x": np.array([e.x for e in ev], np.float64),
            "y": np.array([e.y for e in ev], np.float64),
            "z": np.array([e.z for e in ev], np.float64),
            "detail": np.array([e.detail for e in ev], dtype=object),
        }

    def _check(self, tracks: TrackFrame) -> list[FaultEvent]:
        raise NotImplementedError


def shadowed(lost: np.ndarray, others: np.ndarray, radius_m: float) -> np.ndarray:
    """Whether another object sits in front of each lost one on its line of sight.

    The sensor is at the origin (DESIGN.md); an object nearer to it by more than ``radius_m``
    and within ``radius_m`` of the ray to a lost one hides it (a drone behind a drone returns
    nothing): its silence is no vanish.

    Args:
        lost: positions [m], shape [n, 3].
        others: positions [m], shape [m, 3].
        radius_m: how close to the ray an object hides what lies behind it [m].

    Returns:
        bool [n].
    """
    if len(lost) == 0 or len(others) == 0:
        return np.zeros(len(lost), bool)
    rng = np.linalg.norm(lost, axis=1)
    u = lost / np.maximum(rng, 1e-9)[:, None]
    along = others @ u.T  # [others, lost]
    perp2 = np.einsum("od,od->o", others, others)[:, None] - along**2
    front = (along > 0) & (along < rng[None, :] - radius_m) & (perp2 < radius_m * radius_m)
    return front.any(axis=0)


def unlikely_gap(hits, age, misses, miss_probability: float) -> np.ndarray:
    """Whether a run of ``misses`` frames is improbable for a track seen ``hits`` of ``age`` frames.

    With sparse returns (a far drone hit every few frames) long gaps are normal: the run only
    counts when (1 - rate)^misses < ``miss_probability`` (0: every run counts), rate being the
    track's hit rate before this gap, hits / (age - misses).
    """
    if miss_probability <= 0:
        return np.ones(len(hits), bool)
    seen_span = np.asarray(age, np.float64) - np.asarray(misses, np.float64)  # before this gap
    rate = np.clip(np.asarray(hits, np.float64) / np.maximum(seen_span, 1.0), 1e-6, 1.0)
    return np.asarray(misses, np.float64) * np.log1p(-np.minimum(rate, 1 - 1e-12)) < np.log(miss_probability)


class quiet_nan_warnings:
    """Silences numpy's 'All-NaN slice' warning of nanmedian (NaN is the intended answer)."""

    def __enter__(self):
        import warnings

        self._ctx = warnings.catch_warnings()
        self._ctx.__enter__()
        warnings.simplefilter("ignore", RuntimeWarning)

    def __exit__(self, *exc):
        return self._ctx.__exit__(*exc)
