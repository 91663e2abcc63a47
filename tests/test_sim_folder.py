"""A `liswarm simulate` folder: read_frames gives its frames only, and its sensor fills in [sensor]."""

from __future__ import annotations

import numpy as np
import pytest

from liswarm.config import SensorConfig as SensorSection
from liswarm.config import load_config
from liswarm.errors import InputError
from liswarm.io import read_frames
from liswarm.io.registry import simulated_frames
from liswarm.sim import ScenarioConfig, SensorConfig, simulate, write_recording
from liswarm.sources import open_source

MOUNT = dict(position=(5.0, -1.0, 2.0), yaw_deg=30.0, pitch_deg=8.0, roll_deg=1.0)


def _recording(folder, fmt="pcd"):
    scenario = ScenarioConfig(drones=12, birds=1, seconds=0.3, seed=3, clutter=False, faults={},
                              sensor=SensorConfig(**MOUNT))
    return write_recording(simulate(scenario, device="cpu"), folder, fmt=fmt)


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    return _recording(tmp_path_factory.mktemp("sim") / "rec")


def _same_frames(got, want):
    assert len(got) == len(want) > 0
    for a, b in zip(got, want):
        np.testing.assert_array_equal(a.points, b.points)
        assert a.time_s == b.time_s and a.index == b.index


def test_read_frames_on_a_simulate_folder_gives_its_frames_only(folder):
    assert {"truth.csv", "faults.csv", "objects.csv", "plan.npz"} <= {p.name for p in folder.iterdir()}
    got = list(read_frames(folder))
    _same_frames(got, list(read_frames(folder / "frames")))
    assert len(got) == 3 and all(f.source.endswith(".pcd") for f in got)


def test_read_frames_on_a_simulate_folder_of_one_las_file(tmp_path, folder):
    pytest.importorskip("laspy")
    las = _recording(tmp_path / "las", fmt="las")
    assert simulated_frames(las) == las / "frames.las"
    got = list(read_frames(las))
    assert len(got) == 3
    want = list(read_frames(folder))
    for a, b in zip(got, want):  # the same scene: LAS keeps coordinates to its 1 mm scale
        np.testing.assert_allclose(a.points, b.points, atol=1e-3)


def test_simulated_frames_is_none_elsewhere_and_names_missing_frames(tmp_path, folder):
    assert simulated_frames(folder / "frames") is None and simulated_frames(tmp_path) is None
    broken = tmp_path / "broken"
    broken.mkdir()
    (broken / "scenario.toml").write_text((folder / "scenario.toml").read_text())
    with pytest.raises(InputError, match="frames: missing"):
        list(read_frames(broken))


def test_a_simulate_folder_writes_and_gives_its_sensor_section(folder, tmp_path):
    want = SensorSection(model="rosette18", **MOUNT)
    assert load_config(folder / "sensor.toml").sensor == want  # usable as --config
    source = open_source(str(folder))
    assert source.sensor == want and source.truth is not None
    # an older folder without sensor.toml: the pose comes from its scenario.toml
    old = tmp_path / "old"
    old.mkdir()
    for name in ("scenario.toml", "truth.csv", "faults.csv"):
        (old / name).write_bytes((folder / name).read_bytes())
    (old / "frames").symlink_to(folder / "frames")
    assert open_source(str(old)).sensor == want


def test_a_simulated_scenario_source_carries_the_default_mount():
    source = open_source("sim:drones=5,birds=0,seconds=0.1", device="cpu")
    assert source.sensor == SensorConfig().config_section()
    assert source.sensor.position == (0.0, 0.0, 1.5) and source.sensor.pitch_deg == 12.0
