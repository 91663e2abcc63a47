"""Geofence alerts on synthetic track rows: one entry and one exit per crossing (noise on the
edge included), classes, altitude band and loss; JSON lines to a file and over loopback UDP."""

from __future__ import annotations

import json
import socket

import numpy as np
import pytest

from liswarm.errors import InputError
from liswarm.live.alerts import AlertSink, Zone, ZoneAlerts

YARD = Zone("yard", ((0, 0), (40, 0), (40, 30), (0, 30)), z_min=0.0, z_max=60.0)


def crossing(rng, *, z=20.0, noise=0.3, speed=8.0, frames=120):
    """Rows (time, ids, classes, scores, positions) of a drone (id 7) flying along y=15 across
    the yard, plus a bird (id 9) on the same line; positions with Gaussian noise [m]."""
    for k in range(frames):
        t = 0.1 * k
        x = -20.0 + speed * t
        pos = np.array([[x, 15.0, z], [x, 16.0, z]]) + rng.normal(0, noise, (2, 3))
        yield t, [7, 9], ["drone", "bird"], [0.9, 0.8], pos


def run(alerts, rows):
    events = []
    for t, ids, cls, sc, pos in rows:
        events += alerts.update(t, ids, cls, sc, pos)
    return events


def test_one_entry_and_one_exit_for_a_crossing():
    flapped = 0
    for seed in range(10):  # 4 m/s with 0.5 m of jitter: the edge is near for several frames
        rows = list(crossing(np.random.default_rng(seed), noise=0.5, speed=4.0, frames=240))
        events = run(ZoneAlerts([YARD]), rows)
        assert [(e["event"], e["track_id"]) for e in events] == [("confirmed", 7), ("enter", 7), ("exit", 7)]
        enter, leave = events[1], events[2]
        # from x=-20 the edges x=0 and x=40 are crossed at 5 s and 15 s (+ the debounce frame, jitter)
        assert 4.6 <= enter["time_s"] <= 5.5 and 14.6 <= leave["time_s"] <= 15.5
        assert enter["zone"] == "yard" and enter["class"] == "drone" and enter["score"] == 0.9
        assert len(enter["position_m"]) == 3
        flapped += len(run(ZoneAlerts([YARD], debounce_frames=1), rows)) > 3
    assert flapped  # without the debounce the same rows give extra entries and exits


def test_every_class_when_asked_and_altitude_band(rng):
    every = run(ZoneAlerts([YARD], classes=None), crossing(rng))
    assert sorted((e["event"], e["track_id"]) for e in every if e["event"] != "confirmed") == [
        ("enter", 7), ("enter", 9), ("exit", 7), ("exit", 9)]
    above = run(ZoneAlerts([YARD]), crossing(rng, z=80.0))  # over the band: confirmed, never inside
    assert [e["event"] for e in above] == ["confirmed"]


def test_lost_inside_and_end_of_run(rng):
    alerts = ZoneAlerts([YARD], lost_after_s=0.5)
    rows = [r for r in crossing(rng) if r[0] < 5.0]  # the drone vanishes mid-yard at 5 s
    events = run(alerts, rows)
    events += alerts.update(5.2, [], [], [], np.empty((0, 3)))
    assert [e["event"] for e in events] == ["confirmed", "enter"]
    events = alerts.update(5.6, [], [], [], np.empty((0, 3)))
    assert [(e["event"], e["reason"]) for e in events] == [("exit", "lost")]
    again = ZoneAlerts([YARD])
    run(again, [r for r in crossing(rng) if r[0] < 5.0])
    assert [(e["event"], e["reason"]) for e in again.finish(5.0)] == [("exit", "end")]


def test_json_lines_to_a_file_and_udp(tmp_path, rng):
    events = run(ZoneAlerts([YARD]), crossing(rng))
    path = tmp_path / "alerts.jsonl"
    with AlertSink(path) as sink:
        sink.write(events)
    lines = [json.loads(x) for x in path.read_text().splitlines()]
    assert lines == events
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.settimeout(2.0)
    with rx, AlertSink(f"udp://127.0.0.1:{rx.getsockname()[1]}") as sink:
        sink.write(events)
        got = [json.loads(rx.recv(4096)) for _ in events]
    assert got == events


def test_bad_zones_and_rows():
    with pytest.raises(InputError):
        Zone("line", ((0, 0), (1, 1)))
    with pytest.raises(InputError):
        Zone("flat", ((0, 0), (1, 0), (0, 1)), z_min=5, z_max=5)
    with pytest.raises(InputError):
        Zone.from_config({"name": "x"})
    assert Zone.from_config({"name": "a", "polygon": [[0, 0], [1, 0], [0, 1]], "z_max": 9}).z_max == 9.0
    with pytest.raises(InputError):
        ZoneAlerts([YARD]).update(0.0, [1, 2], ["drone"], [0.5], np.zeros((2, 3)))
    with pytest.raises(InputError):
        AlertSink("/nonexistent-dir/alerts.jsonl")
