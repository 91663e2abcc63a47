"""Frame validation, config loading and the CLI surface (no kernels)."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

import liswarm
from liswarm import Frame, InputError
from liswarm.cli import main
from liswarm.config import Config, load_config, write_config


def _frame(n=4, **kw):
    base = dict(
        points=np.zeros((n, 3), np.float32),
        reflectivity=np.zeros(n, np.float32),
        offset_s=np.zeros(n, np.float32),
    )
    base.update(kw)
    return Frame(**base)


def test_frame_accepts_valid_arrays():
    f = _frame(5, time_s=1.5, index=3)
    assert f.point_count == 5 and f.time_s == 1.5 and f.index == 3


@pytest.mark.parametrize(
    "field, value, message",
    [
        ("points", np.zeros((4, 2), np.float32), "shape"),
        ("points", np.zeros((4, 3), np.float64), "dtype"),
        ("points", [[0, 0, 0]] * 4, "numpy array"),
        ("reflectivity", np.zeros(3, np.float32), "rows"),
        ("offset_s", np.zeros(4, np.int32), "dtype"),
        ("truth", np.zeros(4, np.int64), "dtype"),
    ],
)
def test_frame_rejects_wrong_shapes_and_dtypes(field, value, message):
    with pytest.raises(InputError, match=message):
        _frame(4, **{field: value})


def test_frame_rejects_nan_points_directly():
    pts = np.zeros((2, 3), np.float32)
    pts[1, 0] = np.nan
    with pytest.raises(InputError, match="NaN"):
        _frame(2, points=pts)


def test_from_arrays_drops_and_counts_invalid_and_zero_rows():
    pts = np.array([[1, 2, 3], [np.nan, 0, 0], [0, 0, 0], [4, np.inf, 1], [5, 6, 7]], np.float64)
    refl = np.array([10, 20, 30, 40, 50])
    f = Frame.from_arrays(pts, reflectivity=refl, drop_zero_rows=True)
    assert f.dropped_invalid == 2 and f.dropped_empty == 1
    np.testing.assert_array_equal(f.points, np.array([[1, 2, 3], [5, 6, 7]], np.float32))
    np.testing.assert_array_equal(f.reflectivity, [10, 50])
    assert f.points.dtype == np.float32 and f.offset_s.dtype == np.float32


def test_from_arrays_without_reflectivity_gives_nan():
    f = Frame.from_arrays(np.ones((3, 3)))
    assert np.isnan(f.reflectivity).all() and f.dropped_invalid == 0


def test_from_arrays_names_source_on_bad_shape():
    with pytest.raises(InputError, match="scan.pcd"):
        Frame.from_arrays(np.ones((3, 4)), source="scan.pcd")


def test_config_toml_override_and_roundtrip(tmp_path):
    path = tmp_path / "c.toml"
    path.write_text("[cluster]\neps_m = 0.7\nmin_points = 3\n[downsample]\nvoxel_sizes_m = [0.2, 0.1, 0.05]\n")
    cfg = load_config(path)
    assert cfg.cluster.eps_m == 0.7 and cfg.cluster.min_points == 3
    assert cfg.downsample.voxel_sizes_m == (0.2, 0.1, 0.05)
    assert cfg.track == Config().track
    written = write_config(cfg, tmp_path / "out")
    assert load_config(written) == cfg


@pytest.mark.parametrize(
    "text, message",
    [
        ("[nope]\nx = 1\n", "unknown section"),
        ("[cluster]\nepsilon = 1\n", "cluster.epsilon"),
        ("[cluster]\nmin_points = 1.5\n", "integer"),
        ("[preprocess]\nground_enabled = 1\n", "true/false"),
        ("[cluster\n", "not valid TOML"),
    ],
)
def test_config_errors_name_the_key(tmp_path, text, message):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(InputError, match=message):
        load_config(path)


def test_config_missing_file():
    with pytest.raises(InputError, match="not found"):
        load_config("/nonexistent/liswarm.toml")


def test_cli_version(capsys):
    assert main(["--version"]) == 0
    assert liswarm.__version__ in capsys.readouterr().out


def test_cli_unknown_option_is_one_line_error_nonzero(capsys):
    assert main(["run", "--no-such-option"]) == 2
    err = capsys.readouterr().err
    assert "No such option" in err and "Traceback" not in err


def test_cli_console_script_reports_input_error_without_traceback(tmp_path):
    proc = subprocess.run(
        [sys.executable, "-m", "liswarm", "run", str(tmp_path / "missing"), "--out", str(tmp_path / "o")],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1 and "missing" in proc.stderr


def test_import_is_light():
    code = "import sys, liswarm; print(any(m in sys.modules for m in ('torch', 'warp', 'matplotlib')))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60).stdout
    assert out.strip() == "False"


def test_resolve_device_rejects_unknown_and_absent():
    from liswarm.device import resolve_device

    assert resolve_device("cpu") == "cpu"
    with pytest.raises(InputError, match="unknown device"):
        resolve_device("tpu")
    with pytest.raises(InputError, match="not available"):
        resolve_device("cuda:7")


def test_show_preset_loads_by_name_and_differs_from_defaults():
    show = load_config("show")
    # the preset adds the swarm prior (formations) that the defaults leave off
    assert show.track != Config().track and show.track.swarm_radius_m > Config().track.swarm_radius_m
    with pytest.raises(InputError, match="not found"):
        load_config("no-such-preset")
