"""Config sections check themselves: ranges, names, types and paired lengths, one line naming section.field."""

from __future__ import annotations

import dataclasses
import importlib.util
import sys

import pytest

from liswarm import config as config_module
from liswarm.config import (
    AccumulateConfig, ClassifyConfig, ClusterConfig, Config, DownsampleConfig, FaultConfig, PreprocessConfig,
    RuntimeConfig, SensorConfig, TrackConfig, load_config, write_config,
)
from liswarm.errors import InputError


@pytest.mark.parametrize("make, where", [
    (lambda: PreprocessConfig(max_range_m=0.0), "preprocess.max_range_m"),
    (lambda: PreprocessConfig(reflectivity_min=10.0, reflectivity_max=5.0), "preprocess.reflectivity_max"),
    (lambda: PreprocessConfig(outlier_min_neighbors=2, outlier_radius_m=0.0), "preprocess.outlier_radius_m"),
    (lambda: PreprocessConfig(ground_max_tilt_deg=95.0), "preprocess.ground_max_tilt_deg"),
    (lambda: PreprocessConfig(ground_min_inlier_fraction=1.5), "preprocess.ground_min_inlier_fraction"),
    (lambda: DownsampleConfig(voxel_sizes_m=(0.1, -0.05, 0.05)), r"downsample.voxel_sizes_m\[1\]"),
    (lambda: DownsampleConfig(range_steps_m=(150.0, 100.0)), "downsample.range_steps_m"),
    (lambda: DownsampleConfig(range_steps_m=tuple(range(1, 8)), voxel_sizes_m=(0.1,) * 8), "downsample.range_steps_m"),
    (lambda: ClusterConfig(eps_m=float("nan")), "cluster.eps_m"),
    (lambda: ClusterConfig(min_points=0), "cluster.min_points"),
    (lambda: AccumulateConfig(frames=(1, 0, 5, 10)), r"accumulate.frames\[1\]"),
    (lambda: AccumulateConfig(sample_points=0), "accumulate.sample_points"),
    (lambda: ClassifyConfig(settled_score=1.5), "classify.settled_score"),
    (lambda: ClassifyConfig(weights=3), "classify.weights"),
    (lambda: TrackConfig(gate_m=-1.0), "track.gate_m"),
    (lambda: TrackConfig(confirm_hits=0), "track.confirm_hits"),
    (lambda: FaultConfig(noise_m=0.0), "faults.noise_m"),
    (lambda: FaultConfig(vanish_seen_share=2.0), "faults.vanish_seen_share"),
    (lambda: FaultConfig(sustain_frames=0), "faults.sustain_frames"),
    (lambda: RuntimeConfig(ring_size=1), "runtime.ring_size"),
    (lambda: RuntimeConfig(streamed="yes"), "runtime.streamed"),
    (lambda: SensorConfig(position=(1.0, 2.0)), "sensor.position"),
    (lambda: SensorConfig(clock_offset_s=float("inf")), "sensor.clock_offset_s"),
])
def test_a_bad_value_is_one_line_naming_section_field_and_value(make, where):
    with pytest.raises(InputError, match=where) as info:
        make()
    assert "\n" not in str(info.value) and "got" in str(info.value)


@pytest.mark.parametrize("make, where, names", [
    (lambda: ClusterConfig(space="polar"), "cluster.space", "metric, angular"),
    (lambda: TrackConfig(motion_model="kalman9000"), "track.motion_model", "constant_velocity"),
    (lambda: TrackConfig(cost="iou"), "track.cost", "mahalanobis, euclidean"),
    (lambda: SensorConfig(model="hap"), "sensor.model", "rosette18, avia, tele15, mid360"),
])
def test_an_unknown_name_lists_the_valid_ones(make, where, names):
    with pytest.raises(InputError, match=where) as info:
        make()
    assert names in str(info.value)


@pytest.mark.parametrize("make, where", [
    (lambda: DownsampleConfig(voxel_sizes_m=(0.2, 0.1, 0.075, 0.05)), "downsample.voxel_sizes_m"),
    (lambda: AccumulateConfig(range_edges_m=(50.0, 100.0), frames=(1, 3, 5, 10)), "accumulate.frames"),
])
def test_paired_tuples_need_one_more_value_than_edges(make, where):
    with pytest.raises(InputError, match=rf"{where}: needs 3 values for the 2 edges of .* got 4"):
        make()


def test_values_are_coerced_to_the_field_types():
    cfg = ClusterConfig(eps_m=1, min_points=3.0)
    assert type(cfg.eps_m) is float and type(cfg.min_points) is int
    assert AccumulateConfig(range_edges_m=[50, 100, 150]).range_edges_m == (50.0, 100.0, 150.0)


def test_name_tables_agree_with_the_stage_registries():
    from liswarm.stages.cluster_space import SPACES
    from liswarm.tracking.models import COSTS, MOTION_MODELS

    assert config_module.CLUSTER_SPACES == SPACES
    assert config_module.MOTION_MODELS == tuple(MOTION_MODELS) and config_module.COSTS == tuple(COSTS)


@pytest.mark.parametrize("text, message", [
    ("[nope]\nx = 1\n", r"unknown section \[nope\] \(valid: preprocess, .*sensor, alerts\)"),
    ("[sensor]\nheight = 1\n", "unknown key sensor.height"),
    ("[classify]\nmodel = 'pointnet'\n", "classify.model was removed"),
    ("[classify]\nsample_points = 64\n", "classify.sample_points was removed .*accumulate.sample_points"),
    ("[track]\ngate_m = -1\n", r"c.toml: track.gate_m: must be > 0.0, got -1"),
    ("[accumulate]\nframes = [1, 3]\n", "accumulate.frames: needs 4 values"),
    ("[faults]\nnoise_m = 'x'\n", "faults.noise_m: expected a number"),
])
def test_toml_errors_name_the_file_and_key(tmp_path, text, message):
    path = tmp_path / "c.toml"
    path.write_text(text)
    with pytest.raises(InputError, match=message):
        load_config(path)


def test_fault_noise_follows_the_tracker_unless_set(tmp_path):
    assert Config().faults.noise_m == TrackConfig().measurement_noise_m
    path = tmp_path / "c.toml"
    path.write_text("[track]\nmeasurement_noise_m = 0.05\n")
    cfg = load_config(path)
    assert cfg.faults.noise_m == 0.05
    assert "noise_m = 0.05" in write_config(cfg, tmp_path / "out").read_text().split("[faults]")[1]
    path.write_text("[track]\nmeasurement_noise_m = 0.05\n[faults]\nnoise_m = 0.2\n")
    assert load_config(path).faults.noise_m == 0.2
    assert Config(track=TrackConfig(measurement_noise_m=0.3)).faults.noise_m == 0.3
    assert Config(track=TrackConfig(measurement_noise_m=0.3), faults=FaultConfig(noise_m=0.1)).faults.noise_m == 0.1


def test_sensor_section_round_trips_through_config_toml(tmp_path):
    path = tmp_path / "c.toml"
    path.write_text("[sensor]\nmodel = 'avia'\nposition = [10, -2.5, 3]\nyaw_deg = 45\npitch_deg = 12.5\n"
                    "roll_deg = -1\nclock_offset_s = 0.25\n")
    cfg = load_config(path)
    assert cfg.sensor == SensorConfig(model="avia", position=(10.0, -2.5, 3.0), yaw_deg=45.0, pitch_deg=12.5,
                                      roll_deg=-1.0, clock_offset_s=0.25)
    again = load_config(write_config(cfg, tmp_path / "out"))
    assert again == cfg and again.sensor.position == (10.0, -2.5, 3.0)


def test_a_recordings_sensor_fills_only_an_unset_section():
    mount = SensorConfig(position=(0.0, 0.0, 1.5), pitch_deg=12.0)
    assert Config().with_sensor(mount).sensor == mount
    assert Config().with_sensor(None).sensor == SensorConfig()
    mine = Config(sensor=SensorConfig(yaw_deg=90.0))
    assert mine.with_sensor(mount).sensor.yaw_deg == 90.0


def test_a_section_of_the_wrong_type_is_an_error():
    with pytest.raises(InputError, match="config.track: expected a TrackConfig, got dict"):
        Config(track={"gate_m": 1.0})


def test_toml_reading_falls_back_to_tomli_without_tomllib(monkeypatch, tmp_path):
    """Python 3.10 has no tomllib: liswarm.config parses with tomli (a dependency there)."""
    pytest.importorskip("tomli")
    monkeypatch.setitem(sys.modules, "tomllib", None)  # `import tomllib` now fails as on 3.10
    spec = importlib.util.spec_from_file_location("liswarm_config_py310", config_module.__file__)
    module = importlib.util.module_from_spec(spec)
    monkeypatch.setitem(sys.modules, spec.name, module)  # dataclasses look their module up
    spec.loader.exec_module(module)
    assert module.tomllib.__name__ == "tomli"
    path = tmp_path / "c.toml"
    path.write_text("[cluster]\neps_m = 0.7\n")
    assert module.load_config(path).cluster.eps_m == 0.7
    path.write_text("[cluster\n")
    with pytest.raises(InputError, match="not valid TOML"):
        module.load_config(path)


def test_every_section_has_a_check():
    for f in dataclasses.fields(Config):
        assert "__post_init__" in vars(type(getattr(Config(), f.name))), f.name
