"""`liswarm run udp://...` end to end on loopback (127.0.0.1 only, bounded time): a simulated
recording replayed as packets gives the tracks and detections of a file run of the same
millimetre-quantised points; summary.json carries the receiver's LiveStats; `liswarm replay`
and the live options fail with one line; --track-rows changed, Parquet parts and the Rerun
options."""

from __future__ import annotations

import csv
import json
import socket
import threading
import time

import numpy as np
import pytest
from test_live_framing import batches, packets_of

from liswarm.cli import main
from liswarm.config import Config, SensorConfig
from liswarm.io import read_frames, write_frames, write_lvx2
from liswarm.live import replay
from liswarm.live.framing import Framer
from liswarm.outputs import run_pipeline
from liswarm.sources import open_source

# a show close to the sensor (the default 150-220 m leaves a handful of points per drone), with the
# ground and trees (a frame of many packets: the LVX2 reader measures the point spacing from them)
SCENE = """[scenario]
drones = 6
birds = 0
seconds = 1.5
seed = 3
clutter = true
faults = {}
distance_m = [40.0, 60.0]
"""


def _rows(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    """A `liswarm simulate` folder's frames as an LVX2 file (LVX2 keeps whole millimetres, as packets do)."""
    folder = tmp_path_factory.mktemp("live_run")
    (folder / "scene.toml").write_text(SCENE)
    assert main(["simulate", "--out", str(folder / "sim"), "--scenario", str(folder / "scene.toml")]) == 0
    # LVX2 point times are package time + slot x the device's point spacing, as packets carry them
    frames = list(read_frames(folder / "sim"))
    return write_lvx2(folder / "show.lvx2", frames)


def _config():
    return Config(runtime=Config().runtime.__class__(streamed=False))


def test_live_run_gives_the_file_runs_tracks(recording, tmp_path):
    # the file: the recording's packets decoded without a socket (points in whole millimetres, times
    # as the packets carry them), as binary PCD frames
    want = list(Framer(frame_period_s=0.1).frames(batches(packets_of(
        [f for f in read_frames(recording) if f.point_count], 2), per=64)))
    write_frames(want, tmp_path / "quantised", fmt="pcd")
    file_source = open_source(str(tmp_path / "quantised"))
    file_summary = run_pipeline(file_source, tmp_path / "file", config=_config(), show_progress=False, report=False)
    source = open_source("udp://127.0.0.1:0", duration_s=20.0, queue_frames=1000)
    url = f"udp://127.0.0.1:{source.receiver.port}"
    done = {}
    runner = threading.Thread(target=lambda: done.update(summary=run_pipeline(
        source, tmp_path / "live", config=_config(), show_progress=False, report=False)))
    runner.start()
    sent = replay(recording, url, sdk=2, rate=4.0)
    time.sleep(0.5)  # the last frame is out once the port has been idle two frame periods
    source.receiver.stop()
    runner.join(30)
    assert not runner.is_alive()
    live = done["summary"]
    assert live["frames"] == file_summary["frames"] == len(want) > 10
    assert live["points"] == file_summary["points"] == sent.points
    stats = live["live"]
    assert (stats["lost"], stats["frames_dropped"], stats["datagrams"]) == (0, 0, sent.packets)
    for name in ("tracks.csv", "detections.csv"):
        assert _rows(tmp_path / "live" / name) == _rows(tmp_path / "file" / name), name
    assert len(_rows(tmp_path / "file" / "tracks.csv")) > 0
    on_disk = json.loads((tmp_path / "live" / "summary.json").read_text())
    assert on_disk["complete"] is True and on_disk["live"]["packets"] == sent.packets


def test_cli_duration_writes_the_summary_with_what_arrived(tmp_path):
    """A port that gets only garbage: the run ends at --duration, summary.json says what came."""
    port = _free_port()
    stop = threading.Event()

    def garbage():
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            while not stop.is_set():
                s.sendto(b"\x05" * 40, ("127.0.0.1", port))
                time.sleep(0.02)

    sender = threading.Thread(target=garbage)
    sender.start()
    try:
        t0 = time.monotonic()
        code = main(["run", f"udp://127.0.0.1:{port}", "--duration", "1.0", "--out", str(tmp_path / "o"), "--quiet"])
        elapsed = time.monotonic() - t0
    finally:
        stop.set()
        sender.join()
    assert code == 0 and elapsed < 30
    summary = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert summary["frames"] == 0 and summary["complete"] is True
    assert summary["live"]["datagrams"] > 10 and sum(summary["live"]["malformed"].values()) == summary["live"][
        "datagrams"]
    assert (tmp_path / "o" / "tracks.csv").read_text().startswith("time_s,frame,track_id")


@pytest.mark.parametrize("argv, message", [
    (["run", "udp://127.0.0.1:x", "--out", "{o}"], "udp://127.0.0.1:x: expected udp://HOST:PORT"),
    (["run", "udp://127.0.0.1:0", "--sdk", "3", "--out", "{o}"], "--sdk: must be 1 or 2, got 3"),
    (["run", "udp://127.0.0.1:0", "--duration", "0", "--out", "{o}"], "--duration: must be > 0"),
    (["run", "sim:drones=1", "--duration", "3", "--out", "{o}"], "--duration: only for udp:// input"),
    (["run", "sim:drones=1,seconds=0.2", "--track-rows", "some", "--out", "{o}"], "--track-rows: unknown mode"),
    (["run", "sim:drones=1,seconds=0.2", "--rerun-spawn", "--out", "{o}"], "--rerun-spawn: needs the viz extra"),
    (["run", "sim:drones=1,seconds=0.2", "--rerun-connect", "127.0.0.1:9876", "--out", "{o}"],
     "--rerun-connect 127.0.0.1:9876: needs the viz extra (rerun-sdk"),
    (["run", "sim:drones=1,seconds=0.2", "--parquet-rotate-s", "-1", "--out", "{o}"], "--parquet-rotate-s: must be"),
    (["replay", "{o}/none.lvx2", "--to", "udp://127.0.0.1:9"], "none.lvx2: no such file or folder"),
    (["replay", "{o}", "--to", "tcp://127.0.0.1:9"], "tcp://127.0.0.1:9: expected udp://HOST:PORT"),
    (["replay", "{o}", "--to", "udp://127.0.0.1:9", "--sdk", "4"], "--sdk: must be 1 or 2, got 4"),
    (["replay", "{o}", "--to", "udp://127.0.0.1:9", "--rate", "-1"], "--rate: must be a finite number >= 0"),
])
def test_one_line_errors(tmp_path, capsys, argv, message):
    code = main([a.format(o=tmp_path) for a in argv])
    err = capsys.readouterr().err.strip()
    assert code == 2 and message in err and len(err.splitlines()) == 1, err


def test_replay_command_sends_every_packet(recording, capsys):
    from liswarm.live import open_udp_source

    with open_udp_source("udp://127.0.0.1:0", queue_frames=100) as src:
        assert main(["replay", str(recording), "--to", f"udp://127.0.0.1:{src.port}", "--sdk", "1",
                     "--rate", "0"]) == 0
        time.sleep(0.4)
        src.stop()
        got = list(src.frames)
    want = list(read_frames(recording))
    assert [f.point_count for f in got] == [f.point_count for f in want]
    out = capsys.readouterr().out  # "sent N packets (...)"
    assert out.startswith("sent ") and src.stats.datagrams == int(out.split()[1]) > 100


def test_track_rows_changed_keeps_measured_and_changed_rows(recording, tmp_path):
    sim = str(recording.parent / "sim")
    every = main(["run", sim, "--out", str(tmp_path / "a"), "--quiet", "--no-report"])
    changed = main(["run", sim, "--out", str(tmp_path / "b"), "--quiet", "--no-report", "--track-rows", "changed"])
    assert every == changed == 0
    a, b = _rows(tmp_path / "a" / "tracks.csv"), _rows(tmp_path / "b" / "tracks.csv")
    # brute force: a row of every-mode is kept iff measured, new, or its label differs from the
    # track's row in the previous frame (coasting rows of one state otherwise repeat)
    prev, want = {}, []
    for r in a:
        key, frame = r["track_id"], int(r["frame"])
        last = prev.get(key)
        new = last is None or last[0] != frame - 1
        if int(r["points"]) > 0 or new or last[1] != r["label"]:
            want.append(r)
        prev[key] = (frame, r["label"])
    assert len(a) > 0
    assert {tuple(r.items()) for r in want} <= {tuple(r.items()) for r in b}
    assert {tuple(r.items()) for r in b} <= {tuple(r.items()) for r in a}


def test_parquet_parts_hold_the_csv_rows(recording, tmp_path):
    pq = pytest.importorskip("pyarrow.parquet")
    spec = str(recording.parent / "sim")
    assert main(["run", spec, "--out", str(tmp_path / "a"), "--quiet", "--no-report"]) == 0
    assert main(["run", spec, "--out", str(tmp_path / "b"), "--quiet", "--no-report", "--parquet-rotate-s", "0.5"]) == 0
    parts = sorted((tmp_path / "b").glob("tracks.part-*.parquet"))
    assert len(parts) >= 2 and not (tmp_path / "b" / "tracks.csv").exists()
    rows = _rows(tmp_path / "a" / "tracks.csv")
    tables = [pq.read_table(p).to_pydict() for p in parts]
    assert sum(len(t["frame"]) for t in tables) == len(rows)
    for t in tables:  # each part spans less than 0.5 s of data time
        assert max(t["time_s"]) - min(t["time_s"]) < 0.5
    got = [(int(f), int(i), round(x, 4)) for t in tables for f, i, x in zip(t["frame"], t["track_id"], t["x"])]
    assert got == [(int(r["frame"]), int(r["track_id"]), float(r["x"])) for r in rows]


def test_level_from_gravity_against_the_sensor_rotation(rng):
    from liswarm.geometry import sensor_rotation
    from liswarm.live.session import level_from_gravity, sensor_from_gravity

    for _ in range(200):
        yaw, pitch, roll = rng.uniform(-180, 180), rng.uniform(-80, 80), rng.uniform(-170, 170)
        up = sensor_rotation(yaw, pitch, roll).T @ np.array([0.0, 0.0, 1.0])  # gravity's reading, sensor frame
        accel = up * rng.uniform(0.9, 1.1) + rng.normal(scale=1e-9, size=3)
        p, r = level_from_gravity(accel)
        np.testing.assert_allclose((p, r), (pitch, roll), atol=1e-5)
        # the levelled pose maps the reading onto world up, whatever the yaw
        np.testing.assert_allclose(sensor_rotation(0.0, p, r) @ up, [0, 0, 1], atol=1e-7)
    s = sensor_from_gravity(SensorConfig(yaw_deg=30.0), (0.0, 0.0, 1.0))
    assert (s.pitch_deg, s.roll_deg, s.yaw_deg) == (0.0, 0.0, 30.0)
    from liswarm.errors import InputError

    for bad in [(0, 0, 0), (np.nan, 0, 1), (1, 2)]:
        with pytest.raises(InputError, match="accel_g"):
            level_from_gravity(bad)


def test_a_drone_crossing_a_zone_gives_one_entry_and_one_exit(tmp_path):
    """A simulated drone flies across a zone: --alerts writes exactly one entry and one exit."""
    from liswarm.config import AlertsConfig
    from liswarm.live.session import RunAlerts
    from liswarm.sim import SensorConfig as SimSensor
    from liswarm.sim import TargetSpec, simulate_targets
    from liswarm.sources import Source

    # sensor at the origin looking along +x, level: its frame is the world frame
    sim = simulate_targets([TargetSpec(kind="drone", span_m=0.6, position=(40.0, -4.0, 0.0), velocity=(0.0, 3.2, 0.0))],
                           seconds=2.5, sensor=SimSensor(position=(0.0, 0.0, 0.0), pitch_deg=0.0), seed=1)
    zone = {"name": "yard", "polygon": [[30.0, -1.0], [50.0, -1.0], [50.0, 1.0], [30.0, 1.0]], "z_min": -5.0,
            "z_max": 5.0}
    from liswarm.config import PreprocessConfig, RuntimeConfig

    # no ground in the scene: a RANSAC plane through the drone's own returns would remove it
    config = Config(preprocess=PreprocessConfig(ground_enabled=False), runtime=RuntimeConfig(streamed=False),
                    alerts=AlertsConfig(zones=[zone]))
    source = Source(frames=sim.frames(), frame_count=sim.frame_count, description="one drone crossing")
    path = tmp_path / "alerts.jsonl"
    summary = run_pipeline(source, tmp_path / "out", config=config, show_progress=False, report=False,
                           observers=[RunAlerts(path, config.alerts)])
    events = [json.loads(line) for line in path.read_text().splitlines()]
    zone_events = [e for e in events if e["event"] in ("enter", "exit")]
    assert [e["event"] for e in zone_events] == ["enter", "exit"], events
    enter, leave = zone_events
    assert enter["zone"] == leave["zone"] == "yard" and enter["track_id"] == leave["track_id"]
    assert -1.5 < enter["position_m"][1] < 0.5 and 0.0 < leave["position_m"][1] < 2.0  # debounced: just past the edges
    assert enter["class"] == "drone" and 0 <= enter["score"] <= 1 and enter["time_s"] < leave["time_s"]
    confirmed = [e for e in events if e["event"] == "confirmed"]
    assert len(confirmed) >= 1 and confirmed[0]["time_s"] <= enter["time_s"]
    assert summary["alerts"] == {"target": str(path), "events": len(events)}
