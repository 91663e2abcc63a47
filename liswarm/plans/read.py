"""`read_plan`: one entry point for every plan format, picked by suffix and content."""

from __future__ import annotations

import zipfile
from pathlib import Path

import numpy as np

from liswarm.errors import InputError
from liswarm.plans.plan import Plan

__all__ = ["read_plan", "read_plan_npz"]

_FORMATS = ".skyc (Skybrush), .zip (Skybrush .skyc or zipped CSV), .csv (drone,time_s,x,y,z), .npz (liswarm simulate)"


def read_plan_npz(path) -> Plan:
    """Reads the ``plan.npz`` that ``liswarm simulate`` writes (positions per frame, linear between frames).

    Drones are named ``drone_<id>`` after ``drone_ids``.
    """
    path = Path(path)
    try:
        with np.load(path) as z:
            times, positions, ids = z["times_s"], z["positions"], z["drone_ids"]
    except (OSError, ValueError, KeyError, zipfile.BadZipFile) as e:
        raise InputError(f"{path}: not a liswarm plan.npz (needs times_s, positions, drone_ids: {e})") from None
    try:
        return Plan.from_samples([f"drone_{int(i)}" for i in ids], times, positions, drone_ids=ids)
    except InputError as e:
        raise InputError(f"{path}: {e}") from None


def read_plan(path) -> Plan:
    """Reads a show plan.

    Args:
        path: a ``.skyc``, a Skybrush zipped CSV, a ``drone,time_s,x,y,z`` CSV, a ``plan.npz``, or a
            ``liswarm simulate`` folder (its ``plan.skyc``, else its ``plan.npz``).

    Returns:
        The `Plan` (show frame: metres, seconds).

    Raises:
        InputError: for a missing file, an unknown format, or a bad plan (one line naming the file and drone).
    """
    from liswarm.plans.csv_plans import read_plain_csv, read_zipped_csv
    from liswarm.plans.skyc import read_skyc

    path = Path(path)
    if path.is_dir():
        for name in ("plan.skyc", "plan.npz"):
            if (path / name).is_file():
                return read_plan(path / name)
        raise InputError(f"{path}: folder holds no plan.skyc or plan.npz")
    if not path.is_file():
        raise InputError(f"{path}: no such plan file")
    suffix = path.suffix.lower()
    if suffix == ".npz":
        return read_plan_npz(path)
    if suffix == ".csv":
        return read_plain_csv(path)
    if zipfile.is_zipfile(path):
        if suffix == ".skyc":
            return read_skyc(path)
        with zipfile.ZipFile(path) as zf:
            has_show = "show.json" in zf.namelist()
        return read_skyc(path) if has_show else read_zipped_csv(path)
    if suffix in (".skyc", ".zip"):
        raise InputError(f"{path}: not a zip archive (a {suffix} plan is one)")
    raise InputError(f"{path}: unknown plan format {suffix or '(no suffix)'!r} (valid: {_FORMATS})")
