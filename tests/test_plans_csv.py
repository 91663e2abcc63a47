"""CSV plans (Skybrush zipped CSV, plain drone,time_s,x,y,z), read_plan's dispatch, and bad input."""

from __future__ import annotations

import zipfile

import numpy as np
import pytest

from liswarm.errors import InputError
from liswarm.plans import read_plan


def _zipped(path, files: dict):
    with zipfile.ZipFile(path, "w") as zf:
        for name, text in files.items():
            zf.writestr(name, text)
    return path


def test_zipped_csv_is_linear_between_rows(tmp_path):
    a = "Time_msec,x,y,z,Red,Green,Blue\n0,0,0,0,255,0,0\n1000,2,0,4,255,0,0\n3000,2,6,4,0,0,0\n"
    b = "0,10,10,10\n500,11,10,10\n"  # no header, no colours
    plan = read_plan(_zipped(tmp_path / "export.zip", {"Drone 1.csv": a, "sub/Drone 2.csv": b, "README.txt": "x"}))
    assert plan.drone_names == ("Drone 1", "Drone 2")
    np.testing.assert_allclose(plan.positions(0.5), [[1, 0, 2], [11, 10, 10]], atol=1e-12)
    np.testing.assert_allclose(plan.positions(2.0), [[2, 3, 4], [11, 10, 10]], atol=1e-12)
    assert plan.end_s == 3.0


def test_plain_csv_interleaved_rows_and_header(tmp_path):
    (tmp_path / "p.csv").write_text("drone,time_s,x,y,z,note\nA,0,0,0,0,x\nB,0,5,5,5,y\nA,2,2,0,0,\nB,1,5,5,7,\n")
    plan = read_plan(tmp_path / "p.csv")
    assert plan.drone_names == ("A", "B")
    np.testing.assert_allclose(plan.positions(0.5), [[0.5, 0, 0], [5, 5, 6]], atol=1e-12)
    (tmp_path / "q.csv").write_text("x,0,1,2,3\nx,1,1,2,4\n")  # headerless: the column order
    np.testing.assert_allclose(read_plan(tmp_path / "q.csv").positions(0.25), [[1, 2, 3.25]], atol=1e-12)


def test_npz_and_simulate_folder(tmp_path, rng):
    pos = rng.normal(size=(4, 3, 3)).astype(np.float32)
    np.savez(tmp_path / "plan.npz", times_s=np.arange(4) * 0.1, positions=pos, drone_ids=np.array([0, 1, 2]))
    plan = read_plan(tmp_path)
    assert plan.drone_names == ("drone_0", "drone_1", "drone_2")
    np.testing.assert_allclose(plan.positions(0.1), pos[1], atol=1e-6)


@pytest.mark.parametrize("files,match", [
    ({"d1.csv": "Time_msec,x,y,z\n0,0,0,0\n0,1,1,1\n"}, "'d1'.*row 2: time 0.0 s does not increase"),
    ({"d1.csv": "0,0,0,0\n100,nan,1,1\n"}, "'d1'.*line 2: non-finite"),
    ({"d1.csv": "0,0,0\n"}, "'d1'.*line 1: expected Time_msec"),
    ({"d1.csv": "Time_msec,x,y,z\n"}, "'d1'.*no rows"),
    ({"d1.csv": "0,0,0,zz\n"}, "'d1'.*not a number"),
    ({"notes.txt": "hello"}, "no show.json and no per-drone CSV"),
])
def test_bad_zipped_csv(tmp_path, files, match):
    path = _zipped(tmp_path / "bad.zip", files)
    with pytest.raises(InputError, match=match) as e:
        read_plan(path)
    assert str(path) in str(e.value) and "\n" not in str(e.value)


@pytest.mark.parametrize("text,match", [
    ("drone,time_s,x,y,z\nA,1,0,0,0\nA,0.5,0,0,0\n", "line 3: drone 'A': time 0.5 s does not increase"),
    ("drone,time_s,x,y,z\nA,1,0,inf,0\n", r"line 2 \(drone 'A'\): non-finite"),
    ("drone,time,x,y,z\nA,1,0,0,0\n", "lacks column.*time_s"),
    ("drone,time_s,x,y,z\nA,1,0\n", "line 2: expected drone,time_s,x,y,z"),
    ("drone,time_s,x,y,z\n", "no plan rows"),
])
def test_bad_plain_csv(tmp_path, text, match):
    (tmp_path / "bad.csv").write_text(text)
    with pytest.raises(InputError, match=match) as e:
        read_plan(tmp_path / "bad.csv")
    assert "bad.csv" in str(e.value)


def test_dispatch_errors(tmp_path):
    with pytest.raises(InputError, match="no such plan file"):
        read_plan(tmp_path / "missing.skyc")
    (tmp_path / "p.txt").write_text("x")
    with pytest.raises(InputError, match="unknown plan format '.txt'"):
        read_plan(tmp_path / "p.txt")
    with pytest.raises(InputError, match="no plan.skyc or plan.npz"):
        read_plan(tmp_path)
    (tmp_path / "plan.npz").write_bytes(b"junk")
    with pytest.raises(InputError, match="not a liswarm plan.npz"):
        read_plan(tmp_path / "plan.npz")
