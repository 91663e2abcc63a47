"""Optional visual log of a run: a rerun (.rrd) recording of points, clusters and tracks.

`open_viewer` returns a `NullViewer` when visualisation is off or the `viz` extra is missing, so
the run loop never branches on it (kiss-icp's null-object viewer).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from liswarm.errors import InputError

__all__ = ["NullViewer", "RerunRecorder", "open_viewer"]


class NullViewer:
    """Does nothing; stands in when no recording is wanted."""

    def log_frame(self, frame, result) -> None:
        pass

    def close(self) -> None:
        pass


class RerunRecorder:
    """Writes raw points, cluster centroids and track positions per frame to a .rrd file."""

    def __init__(self, path: str | Path):
        import rerun as rr

        self._rr = rr
        self.path = Path(path)
        self._rec = rr.RecordingStream("liswarm")
        self._rec.save(str(self.path))

    def log_frame(self, frame, result) -> None:
        rr, rec = self._rr, self._rec
        rec.set_time("frame", sequence=int(frame.index))
        rec.set_time("time", duration=float(frame.time_s))
        rec.log("points", rr.Points3D(frame.points, radii=0.03, colors=[160, 160, 160]))
        d = result.detections
        if len(d.points):
            rec.log("clusters", rr.Points3D(d.position, radii=0.15, colors=[255, 140, 0], labels=[str(v) for v in d.label]))
        confirmed = [t for t in result.tracks if t.state in ("confirmed", "lost")]
        if confirmed:
            ids = np.array([t.track_id for t in confirmed])
            rec.log("tracks", rr.Points3D(np.array([t.position for t in confirmed]), radii=0.2, class_ids=ids % 256,
                                          labels=[f"{t.track_id} {t.label}" for t in confirmed]))
        for ev in result.faults:
            rec.log("faults", rr.TextLog(f"{ev.kind} track {ev.track_id} at ({ev.x:.1f}, {ev.y:.1f}, {ev.z:.1f}): {ev.detail}"))

    def close(self) -> None:
        self._rec.flush()


def open_viewer(rerun_path: str | Path | None):
    """A `RerunRecorder` writing ``rerun_path``, or a `NullViewer` when it is None."""
    if rerun_path is None:
        return NullViewer()
    try:
        import rerun  # noqa: F401
    except ImportError:
        raise InputError(f"--rerun {rerun_path}: needs the viz extra (pip install 'liswarm[viz]')") from None
    return RerunRecorder(rerun_path)
