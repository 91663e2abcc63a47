"""Fault events, and what the fault tests share: kinds, g, the run and onset grids."""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["FAULT_KINDS", "FaultEvent"]

FAULT_KINDS = ("fall", "drift", "freeze", "vanish", "split")
G = 9.81  # [m/s²]
_RUN = 8  # off-plan detections kept per track
_ONSET_STEP_S = 0.02  # grid of fault onsets tried by the plan fits
_SIGHTINGS_S = 30.0  # detections kept to tell whether a silent slot's line of sight is open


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


class quiet_nan_warnings:
    """Silences numpy's 'All-NaN slice' warning of nanmedian (NaN is the intended answer)."""

    def __enter__(self):
        import warnings

        self._ctx = warnings.catch_warnings()
        self._ctx.__enter__()
        warnings.simplefilter("ignore", RuntimeWarning)

    def __exit__(self, *exc):
        return self._ctx.__exit__(*exc)
