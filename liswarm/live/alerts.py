"""Geofence zones and alerts: JSON lines as they happen, for prisons, airports and venues.

A `Zone` is a polygon in the world frame (x, y [m]) with an altitude band (z [m]) and a name.
`ZoneAlerts.update` takes one frame's track rows (id, class, score, position) and returns the
events of that frame: a track of an alerting class first seen ("confirmed"), and a track
entering or leaving a zone ("enter", "exit"). A change of side counts only after it has held
`debounce_frames` frames in a row, so a track that jitters on an edge gives one entry and one
exit, not a burst. A track that disappears while inside exits after `lost_after_s` ("lost").
`AlertSink` writes each event as one JSON line to a file (flushed per line) or a UDP datagram.
"""

from __future__ import annotations

import json
import socket
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from liswarm.errors import InputError

__all__ = ["AlertSink", "Zone", "ZoneAlerts"]


@dataclass(frozen=True)
class Zone:
    """A named polygon (world x, y vertices [m], [K, 2]) with an altitude band [z_min, z_max] [m]."""

    name: str
    polygon: tuple[tuple[float, float], ...]
    z_min: float = -np.inf
    z_max: float = np.inf

    def __post_init__(self):
        poly = np.asarray(self.polygon, np.float64)
        if poly.ndim != 2 or poly.shape[0] < 3 or poly.shape[1] != 2 or not np.isfinite(poly).all():
            raise InputError(f"zone {self.name!r}: polygon must be >= 3 finite (x, y) vertices, got {self.polygon!r}")
        if not self.z_min < self.z_max:
            raise InputError(f"zone {self.name!r}: altitude band needs z_min < z_max, got {self.z_min}, {self.z_max}")

    @classmethod
    def from_config(cls, entry: dict) -> Zone:
        """A zone from a config table: name, polygon [[x, y], ...], optional z_min, z_max."""
        try:
            return cls(name=str(entry["name"]), polygon=tuple(tuple(map(float, v)) for v in entry["polygon"]),
                       z_min=float(entry.get("z_min", -np.inf)), z_max=float(entry.get("z_max", np.inf)))
        except (KeyError, TypeError, ValueError) as err:
            raise InputError(f"zone {entry.get('name', '?')!r}: needs name and polygon [[x, y], ...] ({err})") from None

    def contains(self, positions: np.ndarray) -> np.ndarray:
        """Which positions [N, 3] [m] lie inside (polygon by matplotlib's Path, band inclusive)."""
        from matplotlib.path import Path as _Path

        pos = np.asarray(positions, np.float64).reshape(-1, 3)
        inside = _Path(np.asarray(self.polygon)).contains_points(pos[:, :2])
        return inside & (pos[:, 2] >= self.z_min) & (pos[:, 2] <= self.z_max)


class ZoneAlerts:
    """Confirmed / enter / exit events from per-frame track rows.

    Args:
        zones: the geofence zones.
        classes: track classes that alert (others are ignored); None = every class.
        min_score: rows below this class score are ignored.
        debounce_frames: frames a change of side must hold before it counts.
        lost_after_s: a track unseen this long is gone (an exit if it was inside) [s].
    """

    def __init__(self, zones: Iterable[Zone], *, classes: Iterable[str] | None = ("drone",), min_score: float = 0.0,
                 debounce_frames: int = 2, lost_after_s: float = 2.0):
        self.zones = list(zones)
        if debounce_frames < 1:
            raise InputError(f"debounce_frames: must be >= 1, got {debounce_frames}")
        self.classes = None if classes is None else set(classes)
        self.min_score, self.debounce, self.lost_after_s = float(min_score), int(debounce_frames), float(lost_after_s)
        self._inside: dict[tuple[int, str], bool] = {}  # (track, zone) -> counted side
        self._streak: dict[tuple[int, str], int] = {}  # frames the other side has held
        self._last: dict[int, tuple[float, str, float, tuple]] = {}  # track -> (time, class, score, position)

    def update(self, time_s: float, ids, classes, scores, positions) -> list[dict]:
        """Events of one frame. ids [N] int, classes [N] str, scores [N], positions [N, 3] [m]."""
        ids = np.asarray(ids, np.int64).reshape(-1)
        pos = np.asarray(positions, np.float64).reshape(-1, 3)
        scores = np.asarray(scores, np.float64).reshape(-1)
        classes = [str(c) for c in classes]
        if not (ids.size == pos.shape[0] == scores.size == len(classes)):
            raise InputError(f"alerts: ids, classes, scores and positions must have one row each, got "
                             f"{ids.size}, {len(classes)}, {scores.size}, {pos.shape[0]}")
        keep = np.array([(self.classes is None or c in self.classes) for c in classes], bool)
        keep &= (scores >= self.min_score) & np.isfinite(pos).all(axis=1)
        events = []
        inside = {z.name: z.contains(pos) for z in self.zones} if pos.size else {}
        for i in np.flatnonzero(keep).tolist():
            tid, row = int(ids[i]), (classes[i], float(scores[i]), tuple(float(v) for v in pos[i]))
            if tid not in self._last:
                events.append(_event("confirmed", time_s, tid, *row))
            self._last[tid] = (float(time_s), *row)
            for z in self.zones:
                events += self._side(time_s, tid, z.name, bool(inside[z.name][i]), row)
        events += self._expire(time_s)
        return events

    def _side(self, time_s, tid, zone, now_inside, row) -> list[dict]:
        key = (tid, zone)
        was = self._inside.get(key, False)
        if now_inside == was:
            self._streak[key] = 0
            return []
        self._streak[key] = self._streak.get(key, 0) + 1
        if self._streak[key] < self.debounce:
            return []
        self._inside[key], self._streak[key] = now_inside, 0
        return [_event("enter" if now_inside else "exit", time_s, tid, *row, zone=zone)]

    def _expire(self, time_s: float) -> list[dict]:
        gone = [t for t, last in self._last.items() if time_s - last[0] > self.lost_after_s]
        return [e for t in gone for e in self._close(t, time_s, "lost")]

    def finish(self, time_s: float) -> list[dict]:
        """Exit events for every track still inside a zone (the end of the run)."""
        return [e for t in list(self._last) for e in self._close(t, time_s, "end")]

    def _close(self, tid: int, time_s: float, reason: str) -> list[dict]:
        _, cls, score, position = self._last.pop(tid)
        out = []
        for z in self.zones:
            if self._inside.pop((tid, z.name), False):
                out.append(_event("exit", time_s, tid, cls, score, position, zone=z.name, reason=reason))
            self._streak.pop((tid, z.name), None)
        return out


def _event(kind: str, time_s: float, tid: int, cls: str, score: float, position: tuple, **extra) -> dict:
    return {"event": kind, "time_s": float(time_s), "track_id": int(tid), "class": cls, "score": round(score, 4),
            "position_m": [round(v, 3) for v in position], **extra}


class AlertSink:
    """Writes events as JSON lines to PATH (flushed per line) or udp://HOST:PORT (a datagram each)."""

    def __init__(self, target: str | Path):
        from liswarm.live.replay import parse_udp_url

        self.target = str(target)
        self._sock = self._file = None
        if self.target.startswith("udp://"):
            self._addr = parse_udp_url(self.target)
            self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        else:
            try:
                self._file = open(self.target, "a", encoding="utf-8")  # noqa: SIM115 - kept open for the run
            except OSError as err:
                raise InputError(f"{self.target}: cannot write alerts: {err.strerror}") from None

    def write(self, events: Iterable[dict]) -> None:
        for e in events:
            line = json.dumps(e, separators=(",", ":"))
            if self._sock is not None:
                self._sock.sendto(line.encode(), self._addr)
            else:
                self._file.write(line + "\n")
                self._file.flush()

    def close(self) -> None:
        for h in (self._sock, self._file):
            if h is not None:
                h.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
