"""Readers picked by name or suffix, and `read_frames`, the one entry point for recordings."""

from __future__ import annotations

import importlib
import os
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from liswarm.errors import InputError
from liswarm.frame import Frame
from liswarm.io._common import cloud_to_frame

__all__ = ["read_frames", "reader_for", "reader_names", "simulated_frames"]


@dataclass(frozen=True)
class _Reader:
    name: str
    suffixes: tuple[str, ...]
    target: str  # "module:function"
    per_file: bool  # True: one file = one frame (`load_*` returns a Cloud); False: a stream of frames

    def load(self):
        module, func = self.target.split(":")
        return getattr(importlib.import_module(module), func)


# order matters only for the error text; suffixes are unique
_READERS = {
    r.name: r
    for r in (
        _Reader("lvx", (".lvx",), "liswarm.io.livox:read_lvx", False),
        _Reader("lvx2", (".lvx2",), "liswarm.io.livox:read_lvx2", False),
        _Reader("pcd", (".pcd",), "liswarm.io.pcd:load_pcd", True),
        _Reader("ply", (".ply",), "liswarm.io.ply:load_ply", True),
        _Reader("las", (".las", ".laz"), "liswarm.io.las:read_las", False),
        _Reader("rosbag1", (".bag",), "liswarm.io.ros:read_ros1", False),
        _Reader("rosbag2", (".db3", ".yaml"), "liswarm.io.ros:read_ros2", False),
        _Reader("mcap", (".mcap",), "liswarm.io.ros:read_mcap", False),
        _Reader("npz", (".npz",), "liswarm.io.arrays:read_npz", False),
        _Reader("npy", (".npy",), "liswarm.io.arrays:read_npy", False),
        _Reader("csv", (".csv",), "liswarm.io.arrays:read_csv", False),
    )
}
# in a folder of frames every file is one frame, whatever its reader does with a lone file
_FRAME_FILE_LOADERS = {
    ".pcd": "liswarm.io.pcd:load_pcd",
    ".ply": "liswarm.io.ply:load_ply",
    ".npy": "liswarm.io.arrays:load_npy",
    ".npz": "liswarm.io.arrays:load_npz",
    ".csv": "liswarm.io.arrays:load_csv",
    ".las": "liswarm.io.las:load_las",
    ".laz": "liswarm.io.las:load_las",
}


def reader_names() -> list[str]:
    """Names accepted by `read_frames(reader=...)` and the CLI's ``--reader``."""
    return list(_READERS)


def reader_for(path, reader: str | None = None) -> str:
    """The reader name `read_frames` would use for `path` ("folder" for a folder of frame files)."""
    path = Path(path)
    if reader is not None:
        if reader not in _READERS:
            raise InputError(f"--reader: unknown reader {reader!r} (valid: {', '.join(_READERS)})")
        return reader
    if path.is_dir():
        return "rosbag2" if (path / "metadata.yaml").is_file() else "folder"
    suffix = path.suffix.lower()
    for r in _READERS.values():
        if suffix in r.suffixes:
            return r.name
    valid = sorted(s for r in _READERS.values() for s in r.suffixes)
    raise InputError(f"{path}: unknown file type {suffix!r} (known: {' '.join(valid)}; or pass --reader NAME)")


def _folder_files(folder: Path) -> list[Path]:
    """The frame files of a folder: those of its most common frame suffix, sorted by name.

    Taking one suffix keeps side files (a ground-truth .csv beside .pcd frames) out of the sequence.
    """
    # names and suffixes as strings: a Path per file and its suffix cost more than reading a small frame
    files = [(name, suffix) for name, suffix in _file_names(folder) if suffix in _FRAME_FILE_LOADERS]
    if not files:
        raise InputError(f"{folder}: no frame files ({' '.join(sorted(_FRAME_FILE_LOADERS))}) in this folder")
    counts = Counter(suffix for _, suffix in files)
    suffix = max(_FRAME_FILE_LOADERS, key=lambda s: counts.get(s, 0))  # ties: the order of the table
    return [folder / name for name in sorted(name for name, s in files if s == suffix)]


def _file_names(folder: Path) -> list[tuple[str, str]]:
    """(name, lower-case suffix) of each file in a folder (symlinks followed, as `Path.is_file`)."""
    with os.scandir(folder) as entries:
        return [(e.name, os.path.splitext(e.name)[1].lower()) for e in entries if e.is_file()]


def simulated_frames(folder) -> Path | None:
    """Where a `liswarm simulate` folder (one with scenario.toml) keeps its frames; None for any other path.

    Its other files (truth.csv, faults.csv, objects.csv, plan.npz, …) are truth, not frames.

    Raises:
        InputError: scenario.toml names no format, or the frames it names are missing.
    """
    folder = Path(folder)
    if not (folder / "scenario.toml").is_file():
        return None
    from liswarm.config import read_toml

    fmt = read_toml(folder / "scenario.toml", what="scenario").get("format", "pcd")
    if fmt not in ("pcd", "ros2", "las", "laz", "lvx2"):
        raise InputError(f"{folder / 'scenario.toml'}: unknown recording format {fmt!r}")
    frames = folder / ("frames" if fmt in ("pcd", "ros2") else f"frames.{fmt}")  # as write_recording names them
    if not frames.exists():
        raise InputError(f"{frames}: missing ({folder} is a liswarm simulate folder of {fmt} frames)")
    return frames


def _read_folder(folder: Path, *, frame_period_s: float, reader: str | None) -> Iterator[Frame]:
    forced = None
    if reader is not None:
        # the override names the format of every file in the folder, whatever its suffix
        forced = next((t for s, t in _FRAME_FILE_LOADERS.items() if s in _READERS[reader].suffixes), None)
        if forced is None:
            raise InputError(f"{folder}: reader {reader!r} reads whole recordings, not a folder of frames")
        files = [folder / name for name in sorted(name for name, _ in _file_names(folder))]
    else:
        files = _folder_files(folder)
    loaders = {}  # target -> function, imported once per folder
    for index, file in enumerate(files):
        target = forced or _FRAME_FILE_LOADERS[os.path.splitext(file.name)[1].lower()]
        load = loaders.get(target)
        if load is None:
            module, func = target.split(":")
            load = loaders[target] = getattr(importlib.import_module(module), func)
        cloud = load(file)
        yield cloud_to_frame(cloud, index=index, default_time_s=index * frame_period_s, source=str(file))


def read_frames(path, *, frame_period_s: float = 0.1, reader: str | None = None) -> Iterator[Frame]:
    """Reads a recording as a sequence of frames.

    Args:
        path: a recording file (the reader is picked by suffix: .lvx .lvx2 .pcd .ply .las .laz
            .bag .db3 .mcap .npz .npy .csv), a ROS2 bag folder (with metadata.yaml), or a folder of
            frame files (those of its most common suffix, sorted by name, one frame each); of a
            `liswarm simulate` folder, its frames only (`simulated_frames`).
        frame_period_s: frame length [s]. Streams with per-point times (Livox packs of 50 ms, bags,
            LAS with gps_time) are regrouped into frames of this length; in a folder, a file
            without its own time is frame ``index * frame_period_s``.
        reader: a reader name from `reader_names()` overriding the suffix.

    Yields:
        `Frame` objects, points in the sensor (or, with extrinsics, the vehicle) frame.

    Raises:
        InputError: unknown reader or suffix, a missing optional library (naming the extra),
            or a malformed file (naming the file and byte offset or message index).
    """
    if not (frame_period_s > 0):
        raise InputError(f"frame_period_s: must be > 0, got {frame_period_s}")
    path = Path(path)
    if not path.exists():
        raise InputError(f"{path}: no such file or folder")
    path = (simulated_frames(path) if path.is_dir() else None) or path
    name = reader_for(path, reader)
    if name == "folder" or (path.is_dir() and reader is not None and reader != "rosbag2"):
        yield from _read_folder(path, frame_period_s=frame_period_s, reader=reader)
        return
    spec = _READERS[name]
    func = spec.load()
    if spec.per_file:
        yield cloud_to_frame(func(path), index=0, default_time_s=0.0, source=str(path))
    else:
        yield from func(path, frame_period_s=frame_period_s)
