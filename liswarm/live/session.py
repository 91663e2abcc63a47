"""What a live run adds around the frame loop: a status line, zone alerts, levelling by gravity.

`run_pipeline` tells its ``observers`` of each `FrameResult` (``on_frame``) and of the summary
before it is written (``finish``). `StatusLine` redraws one line on stderr about once a second
(frames/s, points/s, packets lost, frames dropped, live tracks) in place of the progress bar of
a recording; `RunAlerts` turns each frame's tracks and fault events into JSON-line alerts
(`liswarm.live.alerts`). `level_from_gravity` gives the pitch and roll that level the cloud
from an IMU's accelerometer reading, for a run given no [sensor] pose.
"""

from __future__ import annotations

import math
import sys
import time
from collections import deque

import numpy as np

from liswarm.errors import InputError
from liswarm.live.alerts import AlertSink, ZoneAlerts

__all__ = ["RunAlerts", "StatusLine", "level_from_gravity", "sensor_from_gravity"]


class StatusLine:
    """One status line on ``stream`` (stderr), redrawn every ``interval_s`` [s].

    Args:
        receiver: the live receiver (its `LiveStats`: packets lost, frames dropped), or None.
        stream: where to write; a terminal gets the line redrawn in place, anything else a line
            each interval.
        interval_s: seconds between redraws.
    """

    def __init__(self, receiver=None, *, stream=None, interval_s: float = 1.0):
        self.receiver, self.stream, self.interval_s = receiver, stream or sys.stderr, float(interval_s)
        self._window: deque[tuple[float, int]] = deque()  # (wall time, points) of the last interval's frames
        self._next = time.monotonic() + self.interval_s
        self._tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.lines = 0

    def on_frame(self, result) -> None:
        now = time.monotonic()
        self._window.append((now, int(result.points_in)))
        while self._window and now - self._window[0][0] > self.interval_s:
            self._window.popleft()
        if now >= self._next:
            self._next = now + self.interval_s
            self._draw(self.text(len(result.track_frame.reported())))

    def text(self, live_tracks: int) -> str:
        """The line: frames/s and points/s over the last interval, loss and drops so far, live tracks."""
        frames = len(self._window)
        points = sum(p for _, p in self._window)
        span = self.interval_s
        line = f"live: {frames / span:5.1f} frames/s  {points / span:>10,.0f} points/s"
        if self.receiver is not None:
            s = self.receiver.stats
            line += f"  lost {s.lost} packets  dropped {s.frames_dropped} frames"
        return line + f"  {live_tracks} live tracks"

    def _draw(self, line: str) -> None:
        self.lines += 1
        if self._tty:
            self.stream.write("\r\x1b[2K" + line)
        else:
            self.stream.write(line + "\n")
        self.stream.flush()

    def finish(self, summary: dict) -> None:
        if self._tty and self.lines:
            self.stream.write("\n")
            self.stream.flush()


class RunAlerts:
    """JSON-line alerts of a run to a file or udp://HOST:PORT: track confirmed, zone entry and
    exit (`ZoneAlerts`), and each fault event, each with time, track id, class, score, position.

    Args:
        target: PATH or udp://HOST:PORT (`AlertSink`).
        config: the run's [alerts] section (`liswarm.config.AlertsConfig`).
    """

    def __init__(self, target, config):
        self.zones = ZoneAlerts(config.zone_objects(), classes=config.classes, min_score=config.min_score,
                                debounce_frames=config.debounce_frames, lost_after_s=config.lost_after_s)
        self.sink = AlertSink(target)
        self.count = 0
        self._t = 0.0

    def on_frame(self, result) -> None:
        shown = result.track_frame.reported()
        labels = shown.label_names
        events = self.zones.update(result.time_s, shown.track_id, labels, shown.score, shown.position)
        for ev in result.faults:
            events.append(self._fault(ev, shown, labels))
        self._t = float(result.time_s)
        self._write(events)

    def _fault(self, ev, shown, labels) -> dict:
        hit = np.flatnonzero(np.asarray(shown.track_id) == ev.track_id)
        cls, score = (str(labels[hit[0]]), round(float(shown.score[hit[0]]), 4)) if hit.size else ("", None)
        return {"event": "fault", "time_s": float(ev.time_s), "track_id": int(ev.track_id), "class": cls,
                "score": score, "position_m": [round(float(v), 3) for v in (ev.x, ev.y, ev.z)], "kind": ev.kind,
                "detail": ev.detail}

    def _write(self, events: list) -> None:
        self.sink.write(events)
        self.count += len(events)

    def finish(self, summary: dict) -> None:
        self._write(self.zones.finish(self._t))
        self.sink.close()
        summary["alerts"] = {"target": self.sink.target, "events": self.count}


def level_from_gravity(accel_g) -> tuple[float, float]:
    """Pitch and roll [deg] that level a sensor at rest from its accelerometer reading.

    At rest an accelerometer reads the specific force, +1 g straight up, in the sensor frame.
    With the [sensor] convention ``world = yaw @ pitch @ roll @ p`` (`liswarm.geometry.sensor_rotation`),
    the up vector in the sensor frame is ``roll^T pitch^T e_z = (sin p, cos p sin r, cos p cos r)``,
    so ``p = atan2(a_x, hypot(a_y, a_z))`` and ``r = atan2(a_y, a_z)``. Yaw (heading) is not
    observable from gravity and stays as it is.

    Args:
        accel_g: (x, y, z) [g] (any scale: only its direction counts).

    Raises:
        InputError: not three finite numbers, or a vector too short to give a direction.
    """
    a = np.asarray(accel_g, np.float64).reshape(-1)
    if a.size != 3 or not np.isfinite(a).all():
        raise InputError(f"accel_g: expected three finite numbers, got {accel_g!r}")
    if np.linalg.norm(a) < 0.1:  # a sensor in free fall, or no reading
        raise InputError(f"accel_g: {a.tolist()} is too short to give gravity's direction (|a| < 0.1 g)")
    pitch = math.degrees(math.atan2(a[0], math.hypot(a[1], a[2])))
    roll = math.degrees(math.atan2(a[1], a[2]))
    return pitch, roll


def sensor_from_gravity(sensor, accel_g):
    """``sensor`` (a `liswarm.config.SensorConfig`) with the pitch and roll of `level_from_gravity`."""
    import dataclasses

    pitch, roll = level_from_gravity(accel_g)
    return dataclasses.replace(sensor, pitch_deg=pitch, roll_deg=roll)
