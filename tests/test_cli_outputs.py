"""The output folder of `liswarm run` / `demo` / `simulate`: unusable folders, no debris, Ctrl-C,
strict JSON, zero drones, dropped non-finite rows, in-place (live) runs."""

from __future__ import annotations

import csv
import json
import math
import os

import numpy as np
import pytest

from liswarm.cli import main
from liswarm.config import Config
from liswarm.errors import Interrupted
from liswarm.frame import Frame
from liswarm.outputs import run_pipeline
from liswarm.run_summary import json_safe, write_summary
from liswarm.sources import Source


def _strict(text: str):
    """json.loads that refuses NaN / Infinity (what a strict parser does)."""

    def refuse(name):
        raise ValueError(f"not JSON: {name}")

    return json.loads(text, parse_constant=refuse)


def _rows(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def _write_pcd(path, points):
    points = np.asarray(points, float)
    head = ["VERSION 0.7", "FIELDS x y z intensity", "SIZE 4 4 4 4", "TYPE F F F F", "COUNT 1 1 1 1",
            f"WIDTH {len(points)}", "HEIGHT 1", "VIEWPOINT 0 0 0 1 0 0 0", f"POINTS {len(points)}", "DATA ascii"]
    path.write_text("\n".join(head + [f"{x} {y} {z} 50" for x, y, z in points]) + "\n")


def _blob(k, rng, n=30):
    return np.array([60.0, 0.1 * k, 30.0]) + rng.normal(scale=0.08, size=(n, 3))


@pytest.fixture(scope="module")
def small_pcd(tmp_path_factory):
    rng = np.random.default_rng(1)
    folder = tmp_path_factory.mktemp("pcd")
    for k in range(6):
        _write_pcd(folder / f"scan_{k:02d}.pcd", _blob(k, rng))
    return folder


def _frames(n, *, fail_after=None):
    rng = np.random.default_rng(2)
    for k in range(n):
        if fail_after is not None and k == fail_after:
            raise KeyboardInterrupt
        yield Frame.from_arrays(_blob(k, rng), time_s=0.1 * k, index=k)


# ---- unusable output folder: one line, exit 2, before any work ------------------------------

def _no_work(monkeypatch):
    """Makes every way to start work fail loudly: the checks must come first."""
    import liswarm.sim
    import liswarm.sources

    def boom(*a, **k):
        raise AssertionError("work started before the output folder was checked")

    monkeypatch.setattr(liswarm.sources, "open_source", boom)
    monkeypatch.setattr(liswarm.sim, "simulate", boom)


@pytest.mark.parametrize("command", [["run", "sim:drones=2"], ["demo"], ["simulate", "--quiet"]])
@pytest.mark.parametrize("where", ["file", "under_file", "not_writable"])
def test_unusable_output_folder_is_one_line_exit_2(tmp_path, capsys, monkeypatch, command, where):
    _no_work(monkeypatch)
    (tmp_path / "afile").write_text("x")
    out = {"file": tmp_path / "afile", "under_file": tmp_path / "afile" / "sub",
           "not_writable": tmp_path / "ro" / "out"}[where]
    if where == "not_writable":
        (tmp_path / "ro").mkdir()
        real_access = os.access  # root ignores permission bits: ask os.access the way a user's would answer
        monkeypatch.setattr(os, "access", lambda p, mode: False if str(p).endswith("ro") else real_access(p, mode))
    assert main(command + ["--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--out" in err and "Traceback" not in err
    assert {"file": "is a file", "under_file": "is a file", "not_writable": "cannot write"}[where] in err


def test_output_folder_of_other_files_is_refused(tmp_path, capsys, monkeypatch):
    _no_work(monkeypatch)
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "notes.txt").write_text("keep me")
    assert main(["run", "sim:drones=2", "--out", str(tmp_path / "mine")]) == 2
    assert "no liswarm outputs" in capsys.readouterr().err
    assert (tmp_path / "mine" / "notes.txt").read_text() == "keep me"


# ---- no debris; an earlier run's folder is replaced as a whole ------------------------------

def test_failed_run_leaves_nothing(tmp_path, capsys):
    folder = tmp_path / "frames"
    folder.mkdir()
    _write_pcd(folder / "a_0.pcd", _blob(0, np.random.default_rng(0)))
    (folder / "a_1.pcd").write_bytes(b"VERSION 0.7\nFIELDS x y\nDATA binary\n\x00\x01")
    out = tmp_path / "new" / "out"
    assert main(["run", str(folder), "--out", str(out), "--quiet", "--no-report", "--device", "cpu"]) == 2
    assert "a_1.pcd" in capsys.readouterr().err
    assert not (tmp_path / "new").exists()  # neither the folder, a staging folder nor its parent
    assert sorted(p.name for p in tmp_path.iterdir()) == ["frames"]


def test_rerun_into_an_output_folder_replaces_its_outputs(small_pcd, tmp_path):
    out = tmp_path / "out"
    args = ["run", str(small_pcd), "--out", str(out), "--quiet", "--device", "cpu"]
    assert main(args) == 0 and (out / "report.png").is_file()
    (out / "notes.txt").write_text("mine")
    first = (out / "detections.csv").read_text()
    assert main(args + ["--no-report", "--max-frames", "3"]) == 0
    assert not (out / "report.png").exists()  # the earlier run's report does not describe this run
    assert (out / "notes.txt").read_text() == "mine"
    assert _strict((out / "summary.json").read_text())["frames"] == 3
    assert {int(r["frame"]) for r in _rows(out / "detections.csv")} <= {0, 1, 2}
    assert (out / "detections.csv").read_text() != first
    assert not [p for p in tmp_path.iterdir() if "partial" in p.name]


# ---- Ctrl-C ------------------------------------------------------------------------------

@pytest.mark.parametrize("streamed", [True, False])
def test_ctrl_c_leaves_a_consistent_folder(tmp_path, streamed):
    config = Config()
    config.runtime.streamed = streamed
    source = Source(frames=_frames(10, fail_after=4), frame_count=10, description="test frames")
    with pytest.raises(Interrupted) as info:
        run_pipeline(source, tmp_path / "out", config=config, device="cpu", show_progress=False)
    assert info.value.frames == 4 and "interrupted after 4 frames" in str(info.value)
    out = tmp_path / "out"
    summary = _strict((out / "summary.json").read_text())
    assert summary["interrupted"] is True and summary["complete"] is False and summary["frames"] == 4
    dets = _rows(out / "detections.csv")
    assert dets and {int(r["frame"]) for r in dets} <= {0, 1, 2, 3}
    assert (out / "trajectories.csv").read_text().startswith("time_s,frame,track_id")
    assert (out / "tracks.csv").is_file() and (out / "faults.csv").is_file() and (out / "config.toml").is_file()


def test_ctrl_c_on_the_command_line_prints_one_line_and_exits_130(tmp_path, capsys, monkeypatch):
    import liswarm.sources

    monkeypatch.setattr(liswarm.sources, "open_source", lambda *a, **k: Source(
        frames=_frames(10, fail_after=3), frame_count=10, description="test frames"))
    out = tmp_path / "out"
    assert main(["run", "x", "--out", str(out), "--quiet", "--no-report", "--device", "cpu"]) == 130
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["liswarm: interrupted after 3 frames"]
    assert _strict((out / "summary.json").read_text())["interrupted"] is True


def test_ctrl_c_before_the_frame_loop_is_one_line_and_130(tmp_path, capfd, monkeypatch):
    # setting up the show (simulation, kernel compiles) takes seconds: Ctrl-C there is no "Aborted!"/1
    import liswarm.sim

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(liswarm.sim, "simulate", interrupted)
    assert main(["demo", "--drones", "3", "--seconds", "0.5", "--out", str(tmp_path / "d")]) == 130
    err = capfd.readouterr().err.strip().splitlines()
    assert err[-1] == "liswarm: interrupted" and not any("Aborted" in line for line in err)
    assert not (tmp_path / "d").exists()


def test_small_demo_injects_as_many_faults_as_it_has_drones(tmp_path):
    # the defaults ask for 4 faults (one per kind): a 2-drone demo gets 2, not an error about --faults
    out = tmp_path / "d"
    assert main(["demo", "--drones", "2", "--birds", "0", "--seconds", "0.5", "--out", str(out)]) == 0
    summary = _strict((out / "summary.json").read_text())
    assert summary["fault_match"]["injected"] == 2


# ---- live input: in place, marked incomplete until the end ----------------------------------

def test_live_source_writes_in_place_marked_incomplete(tmp_path):
    out = tmp_path / "live"
    seen = []

    def frames():
        for frame in _frames(6):
            if frame.index == 4:  # the run is under way: its folder is already there
                seen.append(_strict((out / "summary.json").read_text()))
                seen.append(len(_rows(out / "detections.csv")))
            yield frame

    summary = run_pipeline(Source(frames=frames(), frame_count=None, description="live", live=True), out,
                           device="cpu", show_progress=False, report=False)
    assert seen[0]["complete"] is False and seen[1] > 0  # rows of frames 0-2 flushed
    assert summary["complete"] is True
    assert _strict((out / "summary.json").read_text())["complete"] is True
    assert not [p for p in tmp_path.iterdir() if "partial" in p.name]


# ---- strict JSON and zero drones ------------------------------------------------------------

def test_json_safe_writes_null_and_names_the_value(tmp_path):
    data = {"a": float("nan"), "b": [1.0, np.float32("-inf")], "c": {"d": np.int64(3)}, "e": (1, 2)}
    notes = {}
    assert json_safe(data, notes) == {"a": None, "b": [1.0, None], "c": {"d": 3}, "e": [1, 2]}
    assert notes == {"a": "nan", "b[1]": "-inf"}
    summary = _strict(write_summary(tmp_path / "s.json", data).read_text())
    assert summary["non_finite"] == {"a": "nan", "b[1]": "-inf"}
    assert not math.isnan(summary["b"][0])


def test_zero_drones_exit_0_everywhere_with_null_metrics(tmp_path):
    assert main(["simulate", "--drones", "0", "--birds", "2", "--seconds", "0.3", "--out", str(tmp_path / "s"),
                 "--device", "cpu", "--quiet"]) == 0
    assert main(["run", "sim:drones=0,birds=2,seconds=0.5", "--out", str(tmp_path / "r"), "--quiet",
                 "--no-report", "--device", "cpu"]) == 0
    assert main(["demo", "--drones", "0", "--birds", "2", "--seconds", "0.5", "--out", str(tmp_path / "d"),
                 "--device", "cpu"]) == 0
    for run in ("r", "d"):
        summary = _strict((tmp_path / run / "summary.json").read_text())  # no NaN / -Infinity any more
        assert summary["metrics"] is None and summary["metrics_live"] is None and "metrics_note" in summary
        assert summary["fault_match"]["injected"] == 0


# ---- non-finite points are counted and reported ---------------------------------------------

def test_dropped_rows_are_counted_per_file_and_reported(tmp_path, capsys):
    rng = np.random.default_rng(3)
    folder = tmp_path / "frames"
    folder.mkdir()
    for k in range(4):
        points = _blob(k, rng)
        if k == 1:
            points[:5] = np.nan
            points[5, 2] = np.inf
        if k == 2:
            points[:] = np.nan  # no finite point at all
        _write_pcd(folder / f"scan_{k}.pcd", points)
    out = tmp_path / "out"
    assert main(["run", str(folder), "--out", str(out), "--quiet", "--no-report", "--device", "cpu"]) == 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "dropped 36 rows" in err[0] and "scan_2.pcd" in err[0]
    dropped = _strict((out / "summary.json").read_text())["dropped_rows"]
    assert dropped["invalid"] == 36
    by_name = {os.path.basename(k): v["invalid"] for k, v in dropped["by_source"].items()}
    assert by_name == {"scan_1.pcd": 6, "scan_2.pcd": 30}
    assert [(f["frame"], os.path.basename(f["source"])) for f in dropped["frames_without_points"]] == [
        (2, "scan_2.pcd")]


# ---- help and messages ----------------------------------------------------------------------

def test_help_reads_right(capsys):
    from liswarm.io import reader_names

    for command in ("run", "demo", "simulate", "train", "eval-classifier"):
        assert main([command, "--help"]) == 0
        text = capsys.readouterr().out
        assert "<bool>" not in text and "Show length ." not in text
    assert main(["demo", "--help"]) == 0
    demo = capsys.readouterr().out
    assert "Show length [s]" in demo and "Random seed" in demo
    assert main(["run", "--help"]) == 0
    run = capsys.readouterr().out
    assert all(name in run for name in reader_names())


def test_unknown_reader_fails_before_any_work(tmp_path, capsys, monkeypatch):
    _no_work(monkeypatch)
    assert main(["run", "sim:drones=2", "--reader", "nope", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "--reader" in err and "pcd" in err and not (tmp_path / "o").exists()


@pytest.mark.parametrize("args, option", [(["--drones", "3", "--faults", "fall=5"], "--faults"),
                                          (["--format", "xyz"], "--format"), (["--drones", "-1"], "--drones")])
def test_messages_name_options_not_internals(tmp_path, capsys, args, option):
    assert main(["simulate", "--out", str(tmp_path / "s"), "--seconds", "0.1", "--quiet"] + args) == 2
    err = capsys.readouterr().err
    assert option in err and "ScenarioConfig" not in err and "fmt:" not in err
