"""CSV show plans: Skybrush's zipped CSV export and a plain long-format CSV (linear between rows).

- Zipped CSV (Skybrush Studio's export): one ``NAME.csv`` per drone, rows
  ``Time_msec, x, y, z[, R, G, B]``, an optional header row starting ``Time``.
- Plain CSV: columns ``drone, time_s, x, y, z`` (header optional, extra columns ignored; rows of
  different drones may interleave, each drone's times must increase).
"""

from __future__ import annotations

import csv
import io
import math
import posixpath
import zipfile
from pathlib import Path

import numpy as np

from liswarm.errors import InputError
from liswarm.plans.plan import Plan

__all__ = ["read_plain_csv", "read_zipped_csv"]

_PLAIN_COLUMNS = ("drone", "time_s", "x", "y", "z")


def _floats(cells, where: str) -> list:
    out = []
    for c in cells:
        try:
            v = float(c)
        except ValueError:
            raise InputError(f"{where}: not a number: {c.strip()!r}") from None
        if not math.isfinite(v):
            raise InputError(f"{where}: non-finite value {c.strip()!r}")
        out.append(v)
    return out


def _linear_drone(times: list, points: list, who: str):
    """Keypoint times [K] and cubic controls [K-1, 4, 3] of a drone moving linearly between rows."""
    if not times:
        raise InputError(f"{who}: no rows")
    t, p = np.array(times), np.array(points).reshape(-1, 3)
    bad = np.nonzero(np.diff(t) <= 0)[0]
    if bad.size:
        k = int(bad[0]) + 1
        raise InputError(f"{who}: row {k + 1}: time {t[k]} s does not increase (previous {t[k - 1]} s)")
    if t.size == 1:
        return t, np.broadcast_to(p[0], (1, 4, 3)).copy()
    w = np.array([0.0, 1 / 3, 2 / 3, 1.0])[None, :, None]
    return t, p[:-1, None, :] + w * (p[1:] - p[:-1])[:, None, :]


def read_zipped_csv(path) -> Plan:
    """Reads a Skybrush zipped-CSV export (one CSV per drone, times in ms) into a `Plan`.

    Raises:
        InputError: naming the file and the drone for a zip without CSVs, a malformed row, a
            non-finite value, or times that do not increase.
    """
    path = Path(path)
    try:
        zf = zipfile.ZipFile(path)
    except (zipfile.BadZipFile, OSError) as e:
        raise InputError(f"{path}: not a readable zip ({e})") from None
    names, times, ctrl = [], [], []
    with zf:
        members = [m for m in zf.namelist() if m.lower().endswith(".csv") and not m.endswith("/")]
        if not members:
            raise InputError(f"{path}: no show.json and no per-drone CSV files in the zip")
        for member in members:
            name = posixpath.splitext(posixpath.basename(member))[0]
            who = f"{path}: drone {name!r} ({member})"
            try:
                text = zf.read(member).decode("utf-8-sig")
            except (UnicodeDecodeError, zipfile.BadZipFile, OSError, EOFError) as e:
                raise InputError(f"{who}: unreadable ({e})") from None
            t_s, pts = [], []
            for line, row in enumerate(csv.reader(io.StringIO(text)), start=1):
                if not row or not "".join(row).strip():
                    continue
                if line == 1 and row[0].strip().lower().startswith("time"):
                    continue  # header: "Time_msec" or "Time [msec]"
                if len(row) < 4:
                    raise InputError(f"{who}: line {line}: expected Time_msec,x,y,z[,R,G,B], got {','.join(row)}")
                v = _floats(row[:4], f"{who}: line {line}")
                t_s.append(v[0] / 1000.0)
                pts.append(v[1:4])
            t, c = _linear_drone(t_s, pts, who)
            names.append(name)
            times.append(t)
            ctrl.append(c)
    if len(set(names)) != len(names):
        dup = next(n for n in names if names.count(n) > 1)
        raise InputError(f"{path}: drone name {dup!r} appears more than once")
    return Plan(names, times, ctrl)


def read_plain_csv(path) -> Plan:
    """Reads a ``drone, time_s, x, y, z`` CSV (positions [m], times [s]) into a `Plan`.

    Raises:
        InputError: naming the file, the line and the drone for a missing column, a malformed row,
            a non-finite value or times that do not increase.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8-sig")
    except (OSError, UnicodeDecodeError) as e:
        raise InputError(f"{path}: unreadable plan CSV ({e})") from None
    rows = csv.reader(io.StringIO(text))
    cols = dict(zip(_PLAIN_COLUMNS, range(5)))
    per: dict[str, tuple[list, list]] = {}
    for line, row in enumerate(rows, start=1):
        if not row or not "".join(row).strip():
            continue
        if line == 1 and row[0].strip().lower() in ("drone", "name"):
            head = [c.strip().lower() for c in row]
            head[0] = "drone"
            missing = [c for c in _PLAIN_COLUMNS if c not in head]
            if missing:
                raise InputError(f"{path}: header lacks column(s) {', '.join(missing)} (need drone,time_s,x,y,z)")
            cols = {c: head.index(c) for c in _PLAIN_COLUMNS}
            continue
        if len(row) <= max(cols.values()):
            raise InputError(f"{path}: line {line}: expected drone,time_s,x,y,z, got {','.join(row)}")
        name = row[cols["drone"]].strip()
        v = _floats([row[cols[c]] for c in _PLAIN_COLUMNS[1:]], f"{path}: line {line} (drone {name!r})")
        t, p = per.setdefault(name, ([], []))
        if t and v[0] <= t[-1]:
            raise InputError(f"{path}: line {line}: drone {name!r}: time {v[0]} s does not increase "
                             f"(previous {t[-1]} s)")
        t.append(v[0])
        p.append(v[1:])
    if not per:
        raise InputError(f"{path}: no plan rows")
    names, times, ctrl = [], [], []
    for name, (t, p) in per.items():
        tt, c = _linear_drone(t, p, f"{path}: drone {name!r}")
        names.append(name)
        times.append(tt)
        ctrl.append(c)
    return Plan(names, times, ctrl)
