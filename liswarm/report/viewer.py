"""Optional visual log of a run: a rerun (.rrd) recording of points, clusters and tracks.

`open_viewer` returns a `NullViewer` when visualisation is off or the `viz` extra is missing, so
the run loop never branches on it (kiss-icp's null-object viewer).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from liswarm.errors import InputError

__all__ = ["NullViewer", "RerunRecorder", "check_viewer", "open_viewer"]


class NullViewer:
    """Does nothing; stands in when no recording is wanted."""

    def log_frame(self, frame, result) -> None:
        pass

    def close(self) -> None:
        pass


class RerunRecorder:
    """Logs raw points, cluster centroids and track positions per frame to a .rrd file and/or a
    live Rerun viewer (``connect``: a running viewer's address; ``spawn``: start one)."""

    def __init__(self, path: str | Path | None = None, *, connect: str | None = None, spawn: bool = False):
        import rerun as rr

        self._rr = rr
        self.path = None if path is None else Path(path)
        self._rec = rr.RecordingStream("liswarm")
        if spawn:
            self._rec.spawn()
        elif connect is not None:
            self._rec.connect_grpc(connect)
        if self.path is not None:
            self._rec.save(str(self.path))

    def log_frame(self, frame, result) -> None:
        rr, rec = self._rr, self._rec
        rec.set_time("frame", sequence=int(frame.index))
        rec.set_time("time", duration=float(frame.time_s))
        rec.log("points", rr.Points3D(frame.points, radii=0.03, colors=[160, 160, 160]))
        d = result.detections
        if len(d.points):
            rec.log("clusters", rr.Points3D(d.position, radii=0.15, colors=[255, 140, 0],
                                            labels=[str(v) for v in d.label]))
        confirmed = [t for t in result.tracks if t.state in ("confirmed", "lost")]
        if confirmed:
            ids = np.array([t.track_id for t in confirmed])
            rec.log("tracks", rr.Points3D(np.array([t.position for t in confirmed]), radii=0.2, class_ids=ids % 256,
                                          labels=[f"{t.track_id} {t.label}" for t in confirmed]))
        for ev in result.faults:
            rec.log("faults", rr.TextLog(
                f"{ev.kind} track {ev.track_id} at ({ev.x:.1f}, {ev.y:.1f}, {ev.z:.1f}): {ev.detail}"))

    def close(self) -> None:
        self._rec.flush()


def check_viewer(rerun_path: str | Path | None, *, connect: str | None = None, spawn: bool = False) -> bool:
    """Whether a view is asked for; checked before any work starts.

    Raises:
        InputError: a view asked for without the viz extra (rerun-sdk; the message names the
            option), or a recording and a live view at once.
    """
    if rerun_path is None and connect is None and not spawn:
        return False
    if rerun_path is not None and (connect is not None or spawn):
        raise InputError(f"--rerun {rerun_path}: a recording and a live view (--rerun-connect/--rerun-spawn) "
                         "cannot be combined; choose one")
    option = f"--rerun {rerun_path}" if rerun_path is not None else (
        "--rerun-spawn" if spawn else f"--rerun-connect {connect}")
    try:
        import rerun  # noqa: F401
    except ImportError:
        raise InputError(f"{option}: needs the viz extra (rerun-sdk: pip install 'liswarm[viz]')") from None
    return True


def open_viewer(rerun_path: str | Path | None, *, connect: str | None = None, spawn: bool = False):
    """A `RerunRecorder` (an .rrd at ``rerun_path``, a live view at ``connect`` or a spawned
    viewer), or a `NullViewer` when none is asked for (`check_viewer` raises for a bad request)."""
    if not check_viewer(rerun_path, connect=connect, spawn=spawn):
        return NullViewer()
    return RerunRecorder(rerun_path, connect=connect, spawn=spawn)
