"""Skybrush compiled shows (``.skyc``): read into a `Plan`, write a `Plan` out.

A ``.skyc`` is a zip with ``show.json`` at its root; any value ``{"$ref": "./path#pointer"}``
stands for (a part of) another JSON file in the zip. Each drone's ``settings.trajectory`` is
``{"version": 1, "points": [[t, [x, y, z], [control points]], ...], "takeoffTime", "landingTime"}``
(metres, seconds): a keypoint ends a Bézier segment that starts at the previous keypoint, with 0
(linear), 1 (quadratic) or 2 (cubic) inner control points. ``meta.timestampOffset`` is added to
every time. ``environment.location`` {origin [lat·1e7, lon·1e7, amsl mm?], orientation [deg]}
places the show frame on Earth.
"""

from __future__ import annotations

import json
import math
import posixpath
import zipfile
from pathlib import Path

import numpy as np

from liswarm.errors import InputError
from liswarm.plans.plan import Plan, ShowLocation, elevate_to_cubic

__all__ = ["read_skyc", "write_skyc"]

_MAX_REF_DEPTH = 32  # deeper $ref chains are cycles in practice


class _Zip:
    """The zip's JSON documents, loaded once each, with `$ref` resolution."""

    def __init__(self, path: Path, zf: zipfile.ZipFile):
        self.path, self.zf = path, zf
        self.names = set(zf.namelist())
        self.docs: dict[str, object] = {}
        self.has_refs: dict[str, bool] = {}  # documents without "$ref" are not walked (big trajectories)

    def load(self, name: str):
        if name not in self.docs:
            try:
                raw = self.zf.read(name).decode("utf-8")
                self.has_refs[name] = "$ref" in raw
                self.docs[name] = json.loads(raw)
            except (json.JSONDecodeError, UnicodeDecodeError) as e:
                raise InputError(f"{self.path}: {name}: not valid JSON ({str(e).splitlines()[0]})") from None
            except (zipfile.BadZipFile, OSError, EOFError) as e:
                raise InputError(f"{self.path}: {name}: unreadable zip member ({e})") from None
        return self.docs[name]

    def resolve(self, value, doc: str, where: str, depth: int = 0):
        """``value`` with every ``{"$ref": ...}`` inside replaced by what it points to."""
        if depth > _MAX_REF_DEPTH:
            raise InputError(f"{self.path}: {where}: $ref chain deeper than {_MAX_REF_DEPTH} (a cycle?)")
        if not self.has_refs[doc]:
            return value
        if isinstance(value, list):
            return [self.resolve(v, doc, f"{where}[{i}]", depth) for i, v in enumerate(value)]
        if not isinstance(value, dict):
            return value
        if "$ref" in value:
            target, target_doc = self._follow(value["$ref"], doc, where)
            return self.resolve(target, target_doc, where, depth + 1)
        if isinstance(value.get("settings"), dict) and isinstance(value["settings"].get("name"), str):
            where = f"{where} (drone {value['settings']['name']!r})"
        return {k: self.resolve(v, doc, f"{where}.{k}", depth) for k, v in value.items()}

    def _follow(self, ref, doc: str, where: str):
        if not isinstance(ref, str):
            raise InputError(f"{self.path}: {where}: $ref must be a string, got {ref!r}")
        file_part, _, pointer = ref.partition("#")
        if "://" in file_part or file_part.startswith("/"):
            raise InputError(f"{self.path}: {where}: $ref {ref!r} points outside the zip")
        name = posixpath.normpath(posixpath.join(posixpath.dirname(doc), file_part)) if file_part else doc
        if name.startswith("..") or name not in self.names:
            raise InputError(f"{self.path}: {where}: $ref {ref!r} points to nothing in the zip")
        target = self.load(name)
        for part in [p for p in pointer.split("/") if p]:  # JSON pointer (RFC 6901)
            part = part.replace("~1", "/").replace("~0", "~")
            try:
                target = target[int(part)] if isinstance(target, list) else target[part]
            except (KeyError, IndexError, ValueError, TypeError):
                raise InputError(f"{self.path}: {where}: $ref {ref!r}: {part!r} not found in {name}") from None
        return target, name


def _number(value, what: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise InputError(f"{what}: expected a number, got {value!r}")
    v = float(value)
    if not math.isfinite(v):
        raise InputError(f"{what}: non-finite value {value!r}")
    return v


def _vector(value, what: str) -> list:
    if not isinstance(value, (list, tuple)) or len(value) != 3:
        raise InputError(f"{what}: expected [x, y, z], got {value!r}")
    return [_number(v, what) for v in value]


def _keypoints(points, who: str, offset_s: float):
    """Times [K], points [K, 3] and cubic controls [K-1, 4, 3] of one trajectory's keypoints."""
    if not isinstance(points, list) or not points:
        raise InputError(f"{who}: trajectory has no points")
    fast = _keypoints_fast(points, offset_s)
    if fast is not None:
        return fast
    return _keypoints_checked(points, who, offset_s)


def _keypoints_fast(points: list, offset_s: float):
    """Whole-array parse of well-formed keypoints; None when anything is off (the checked parse then
    finds and names the bad keypoint)."""
    try:
        t = np.array([e[0] for e in points], np.float64) + offset_s
        p = np.array([e[1] for e in points], np.float64)
        ctrls = [e[2] if len(e) == 3 and e[2] is not None else [] for e in points]
        counts = np.array([len(c) for c in ctrls])
        flat = np.array([x for c in ctrls for x in c], np.float64).reshape(-1, 3)
    except (TypeError, ValueError, IndexError, KeyError):
        return None
    k = len(points)
    if (t.shape != (k,) or p.shape != (k, 3) or counts.max() > 2 or counts[0] or not np.isfinite(t).all()
            or not np.isfinite(p).all() or not np.isfinite(flat).all() or (np.diff(t) <= 0).any()
            or not all(isinstance(e, list) and len(e) in (2, 3) for e in points)):
        return None
    if k == 1:
        return t, np.broadcast_to(p[0], (1, 4, 3)).copy()
    inner = np.zeros((k, 2, 3))
    first = np.cumsum(counts) - counts
    row = np.repeat(np.arange(k), counts)
    inner[row, np.arange(len(flat)) - first[row]] = flat
    return t, elevate_to_cubic(p[:-1], inner[1:], counts[1:], p[1:])


def _keypoints_checked(points: list, who: str, offset_s: float):
    times, pos, inner, counts = [], [], [], []
    for k, entry in enumerate(points):
        at = f"{who}: keypoint {k}"
        if not isinstance(entry, list) or len(entry) not in (2, 3):
            raise InputError(f"{at}: expected [t, [x, y, z], [controls]], got {str(entry)[:60]}")
        times.append(_number(entry[0], f"{at} time") + offset_s)
        pos.append(_vector(entry[1], f"{at} position"))
        ctrl = entry[2] if len(entry) == 3 and entry[2] is not None else []
        if not isinstance(ctrl, list) or len(ctrl) > 2:
            raise InputError(f"{at}: expected at most 2 control points, got {str(ctrl)[:60]}")
        if k == 0 and ctrl:
            raise InputError(f"{at}: the first keypoint starts the trajectory and cannot have control points")
        cp = [_vector(c, f"{at} control point {i}") for i, c in enumerate(ctrl)]
        inner.append(cp + [[0.0, 0.0, 0.0]] * (2 - len(cp)))
        counts.append(len(cp))
        if k and times[-1] <= times[-2]:
            raise InputError(f"{at}: time {entry[0]} s does not increase (previous {points[k - 1][0]} s)")
    t, p = np.array(times), np.array(pos)
    if t.size == 1:
        return t, np.broadcast_to(p[0], (1, 4, 3)).copy()
    ctrl = elevate_to_cubic(p[:-1], np.array(inner[1:]), np.array(counts[1:]), p[1:])
    return t, ctrl


def _location(env, path) -> ShowLocation | None:
    loc = env.get("location") if isinstance(env, dict) else None
    if loc is None:
        return None
    origin = loc.get("origin") if isinstance(loc, dict) else None
    if not isinstance(origin, list) or len(origin) not in (2, 3):
        raise InputError(f"{path}: environment.location.origin: expected [lat·1e7, lon·1e7, amsl mm?], "
                         f"got {origin!r}")
    o = [_number(v, f"{path}: environment.location.origin") for v in origin]
    orient = _number(loc.get("orientation", 0.0), f"{path}: environment.location.orientation")
    return ShowLocation(o[0] / 1e7, o[1] / 1e7, o[2] / 1e3 if len(o) == 3 else None, orient)


def read_skyc(path) -> Plan:
    """Reads a Skybrush ``.skyc`` show into a `Plan` (show frame, metres, seconds).

    Raises:
        InputError: one line naming the file (and the drone) for a file that is not a zip, a missing
            show.json, a dangling ``$ref``, a wrong version, a drone without a trajectory, times that do
            not increase, or non-finite values.
    """
    path = Path(path)
    try:
        zf = zipfile.ZipFile(path)
    except (zipfile.BadZipFile, OSError) as e:
        raise InputError(f"{path}: not a readable .skyc zip ({e})") from None
    with zf:
        z = _Zip(path, zf)
        if "show.json" not in z.names:
            raise InputError(f"{path}: no show.json in the zip")
        show = z.resolve(z.load("show.json"), "show.json", "show.json")
    if not isinstance(show, dict):
        raise InputError(f"{path}: show.json: expected an object")
    if show.get("version") != 1:
        raise InputError(f"{path}: show.json: unsupported version {show.get('version')!r} (expected 1)")
    meta = show.get("meta") if isinstance(show.get("meta"), dict) else {}
    offset = _number(meta.get("timestampOffset", 0.0) or 0.0, f"{path}: meta.timestampOffset")
    drones = (show.get("swarm") or {}).get("drones") if isinstance(show.get("swarm"), dict) else None
    if not isinstance(drones, list) or not drones:
        raise InputError(f"{path}: show.json: swarm.drones is missing or empty")
    names, times, ctrl, homes, takeoff, landing = [], [], [], [], [], []
    for i, drone in enumerate(drones):
        settings = drone.get("settings") if isinstance(drone, dict) else None
        if not isinstance(settings, dict):
            raise InputError(f"{path}: swarm.drones[{i}]: no settings")
        name = str(settings.get("name", f"drone_{i}"))
        who = f"{path}: drone {name!r}"
        traj = settings.get("trajectory")
        if not isinstance(traj, dict):
            raise InputError(f"{who}: no trajectory")
        if traj.get("version") != 1:
            raise InputError(f"{who}: trajectory version {traj.get('version')!r} is not supported (expected 1)")
        t, c = _keypoints(traj.get("points"), who, offset)
        names.append(name)
        times.append(t)
        ctrl.append(c)
        homes.append(_vector(settings["home"], f"{who} home") if "home" in settings else c[0, 0].tolist())
        takeoff.append(_number(traj["takeoffTime"], f"{who} takeoffTime") + offset if "takeoffTime" in traj
                       else t[0])
        landing.append(_number(traj["landingTime"], f"{who} landingTime") + offset if "landingTime" in traj
                       else t[-1])
    if len(set(names)) != len(names):
        dup = next(n for n in names if names.count(n) > 1)
        raise InputError(f"{path}: drone name {dup!r} appears more than once")
    return Plan(names, times, ctrl, location=_location(show.get("environment"), path), homes=np.array(homes),
                takeoff_s=np.array(takeoff), landing_s=np.array(landing))


def write_skyc(plan_or_arrays, path, *, title: str = "liswarm plan", decimals: int = 5) -> Path:
    """Writes a plan as a Skybrush ``.skyc`` (show.json inline, one trajectory per drone).

    Args:
        plan_or_arrays: a `Plan`, or ``(times_s [T], positions [T, D, 3])`` or
            ``(times_s, positions, drone_names)`` sampled positions (linear between samples).
        path: the ``.skyc`` file to write.
        title: ``meta.title``.
        decimals: positions and control points are rounded to this many decimals [m]; times to 6 [s].

    Returns:
        ``path`` as a Path.
    """
    plan = plan_or_arrays
    if not isinstance(plan, Plan):
        if not isinstance(plan, (tuple, list)) or len(plan) not in (2, 3):
            raise InputError("write_skyc: expected a Plan or (times_s, positions[, drone_names])")
        count = np.shape(plan[1])[1] if np.ndim(plan[1]) == 3 else 0
        names = plan[2] if len(plan) == 3 else [f"drone_{i}" for i in range(count)]
        plan = Plan.from_samples(names, plan[0], plan[1])
    tol = 1e-9  # [m] a segment is written at the lowest degree that gives it exactly
    drones = []
    for d, name in enumerate(plan.drone_names):
        knots, ctrl = plan.segments(d)
        # the lowest degree that gives each segment exactly: a zero third difference is at most
        # quadratic, a zero second difference of the quadratic is linear
        cubic = np.abs(ctrl[:, 3] - 3 * ctrl[:, 2] + 3 * ctrl[:, 1] - ctrl[:, 0]).max(axis=1) > tol
        q = (3 * ctrl[:, 1] - ctrl[:, 0]) / 2
        quad = ~cubic & (np.abs(ctrl[:, 0] - 2 * q + ctrl[:, 3]).max(axis=1) > tol)
        ends = np.round(ctrl[:, [0, 3]], decimals).tolist()
        inner = np.round(ctrl[:, 1:3], decimals).tolist()
        qr = np.round(q, decimals).tolist()
        tk = np.round(knots, 6).tolist()
        points = [[tk[0], ends[0][0], []]]
        points += [[tk[k + 1], ends[k][1], inner[k] if cubic[k] else [qr[k]] if quad[k] else []]
                   for k in range(len(ctrl))]
        if len(points) == 2 and not np.abs(ctrl[0] - ctrl[0, 0]).any():
            points = points[:1]  # a drone that never moves
        drones.append({"type": "generic", "settings": {
            "name": name, "home": np.round(plan.homes[d], decimals).tolist(),
            "trajectory": {"version": 1, "points": points, "takeoffTime": round(float(plan.takeoff_s[d]), 6),
                           "landingTime": round(float(plan.landing_s[d]), 6)}}})
    env: dict = {"type": "outdoor"}
    if plan.location is not None:
        loc = plan.location
        origin = [round(loc.latitude_deg * 1e7), round(loc.longitude_deg * 1e7)]
        if loc.amsl_m is not None:
            origin.append(round(loc.amsl_m * 1e3))
        env["location"] = {"origin": origin, "orientation": loc.orientation_deg}
    show = {"version": 1, "environment": env, "meta": {"title": title}, "settings": {}, "swarm": {"drones": drones}}
    path = Path(path)
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED, compresslevel=1) as zf:  # fast, ~4x smaller
        zf.writestr("show.json", json.dumps(show, separators=(",", ":")))
    return path
