"""The output folder of a run: checked before any work, written whole or (live input) in place.

A batch run writes into a staging folder beside the target (``.NAME.liswarm-partial-…``) and moves
its files into place at the end, so a run that fails leaves nothing behind. Into an existing
folder it replaces only the files a run writes (`OUTPUT_FILES`; those of an earlier run that this
one does not write, e.g. the report after ``--no-report``, are removed, so the folder describes one
run); a non-empty folder without liswarm outputs is refused rather than written into. A live (or
unbounded) input writes in place instead, with summary.json marked ``"complete": false`` until the
run ends (`liswarm.outputs.run_pipeline`).
"""

from __future__ import annotations

import os
import secrets
import shutil
from pathlib import Path

from liswarm.errors import InputError

__all__ = ["OUTPUT_FILES", "OutputFolder", "check_output_folder"]

OUTPUT_FILES = ("detections.csv", "tracks.csv", "faults.csv", "trajectories.csv", "summary.json", "config.toml",
                "report.png", "report.html")
_MARKERS = ("summary.json", "detections.csv")  # a folder holding one of these is a liswarm output folder


def _nearest_existing(path: Path) -> Path:
    while not path.exists() and path != path.parent:
        path = path.parent
    return path


def check_output_folder(path: str | Path, *, option: str = "--out", outputs: bool = True) -> Path:
    """Checks that ``path`` can become the output folder, before any work starts.

    Args:
        path: the folder (need not exist).
        option: how the message names it (the CLI option).
        outputs: a run's output folder: an existing non-empty folder must hold liswarm outputs.

    Raises:
        InputError: ``path`` is a file, lies under a file, cannot be created or written, or (with
            ``outputs``) is a non-empty folder of other files.
    """
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise InputError(f"{option} {path}: is a file, not a folder")
    base = _nearest_existing(path.absolute())
    if not base.is_dir():
        raise InputError(f"{option} {path}: {base} is a file, not a folder")
    if not os.access(base, os.W_OK | os.X_OK):
        raise InputError(f"{option} {path}: cannot write in {base} (permission denied)")
    if outputs and path.is_dir() and any(path.iterdir()) and not any((path / m).is_file() for m in _MARKERS):
        raise InputError(f"{option} {path}: folder holds other files and no liswarm outputs; "
                         "choose a new or empty folder")
    return path


class OutputFolder:
    """Where a run writes: ``path`` is the staging folder (batch) or the target itself (in place).

    Args:
        target: the output folder the user named (checked by `check_output_folder`).
        in_place: write into ``target`` directly (live input) instead of staging.
    """

    def __init__(self, target: str | Path, *, in_place: bool = False):
        self.target = Path(target)
        self.in_place = in_place
        missing = []  # folders made for the run, removed again if it fails
        parent = self.target.absolute().parent
        while not parent.exists():
            missing.append(parent)
            parent = parent.parent
        for folder in reversed(missing):
            folder.mkdir()
        self._made = missing
        if in_place:
            self.target.mkdir(exist_ok=True)
            self.path = self.target
        else:
            self.path = self.target.parent / f".{self.target.name}.liswarm-partial-{os.getpid()}-{secrets.token_hex(3)}"
            self.path.mkdir()

    def commit(self) -> Path:
        """Moves the staged files into the target (nothing to do in place); returns the target."""
        if self.in_place:
            return self.target
        if self.target.is_dir() and not any(self.target.iterdir()):
            self.target.rmdir()
        if not self.target.exists():
            self.path.rename(self.target)
            return self.target
        written = {p.name for p in self.path.iterdir()}
        for name in written:
            os.replace(self.path / name, self.target / name)
        for name in set(OUTPUT_FILES) - written:  # an earlier run's file this run does not write
            (self.target / name).unlink(missing_ok=True)
        self.path.rmdir()
        return self.target

    def discard(self) -> None:
        """Removes what a failed batch run wrote (the staging folder, folders made for it)."""
        if self.in_place:
            return
        shutil.rmtree(self.path, ignore_errors=True)
        for folder in self._made:
            try:
                folder.rmdir()
            except OSError:  # something else was put there meanwhile
                break
