"""`write_frames`: a sequence of frames to PCD files, a LAS file, an LVX2 file or a ROS2 bag."""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

from liswarm.errors import InputError
from liswarm.frame import Frame

__all__ = ["write_frames"]

_FORMATS = {"pcd": None, "las": ".las", "laz": ".laz", "lvx2": ".lvx2", "ros2": None}


def write_frames(frames: Iterable[Frame], out, *, fmt: str = "pcd", frame_period_s: float = 0.1) -> Path:
    """Writes frames in a format `read_frames` (and other tools) read back.

    Args:
        frames: the frames, in time order.
        out: ``pcd``: a folder (created), one ``frame_NNNNNN.pcd`` per frame. ``las`` / ``laz`` /
            ``lvx2``: a file path (a path without that suffix is taken as a folder and
            ``frames.<suffix>`` written in it). ``ros2``: the bag folder to create (must not exist).
        fmt: "pcd", "las", "laz", "lvx2" or "ros2".
        frame_period_s: frame length [s]; LVX2 stores it (rounded to ms) as its frame duration.

    Returns:
        The folder or file written.
    """
    if fmt not in _FORMATS:
        raise InputError(f"fmt: unknown output format {fmt!r} (valid: {', '.join(_FORMATS)})")
    out = Path(out)
    if fmt == "pcd":
        from liswarm.io.pcd import write_pcd

        out.mkdir(parents=True, exist_ok=True)
        for i, frame in enumerate(frames):
            write_pcd(out / f"frame_{i:06d}.pcd", frame)
        return out
    if fmt == "ros2":
        from liswarm.io.ros import write_ros2_bag

        return write_ros2_bag(out, frames)
    suffix = _FORMATS[fmt]
    if out.suffix.lower() != suffix:
        out.mkdir(parents=True, exist_ok=True)
        out = out / f"frames{suffix}"
    else:
        out.parent.mkdir(parents=True, exist_ok=True)
    if fmt in ("las", "laz"):
        from liswarm.io.las import write_las

        return write_las(out, frames)
    from liswarm.io.lvx2 import write_lvx2

    return write_lvx2(out, frames)
