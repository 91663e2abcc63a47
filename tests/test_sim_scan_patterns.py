"""Scan patterns of the simulator: FOV bounds, beams per frame, rosette18 as it always was."""

from __future__ import annotations

import math

import numpy as np
import pytest

from liswarm.errors import InputError
from liswarm.sim import SensorConfig, TargetSpec, simulate_targets
from liswarm.sim.scan_patterns import PATTERNS, in_view, local_directions, sensor_for


def _az_el(d):
    return np.degrees(np.arctan2(d[:, 1], d[:, 0])), np.degrees(np.arcsin(np.clip(d[:, 2], -1, 1)))


@pytest.mark.parametrize("name", ["avia", "tele15"])
def test_rosette_patterns_fill_their_datasheet_fov(name):
    p = PATTERNS[name]
    az, el = _az_el(local_directions(p, np.arange(24_000) / p.points_per_s))
    # within the ellipse, and reaching its edges in one frame (a non-repetitive rosette covers it)
    assert ((az / (p.fov_h_deg / 2)) ** 2 + (el / (p.fov_v_deg / 2)) ** 2).max() <= 1.0 + 1e-9
    assert np.abs(az).max() > 0.97 * p.fov_h_deg / 2 and np.abs(el).max() > 0.97 * p.fov_v_deg / 2
    # the next frame does not retrace this one
    nxt = local_directions(p, (24_000 + np.arange(24_000)) / p.points_per_s)
    assert np.abs(nxt - local_directions(p, np.arange(24_000) / p.points_per_s)).max() > 1e-2


def test_mid360_covers_all_azimuths_within_its_elevation_band():
    p = PATTERNS["mid360"]
    az, el = _az_el(local_directions(p, np.arange(20_000) / p.points_per_s))
    assert el.min() >= -7.0 - 1e-9 and el.max() <= 52.0 + 1e-9
    assert el.min() < -6.0 and el.max() > 51.0
    assert np.histogram(az, bins=36, range=(-180, 180))[0].min() > 0  # every 10° of azimuth


def test_divergence_footprint_stays_within_the_beam():
    p = PATTERNS["avia"]
    t = np.arange(100) / p.points_per_s
    centre = local_directions(p, t)
    subs = local_directions(p, t, divergence_mrad=4.887, samples=8, turn=np.linspace(0, 1, 100))
    ang = np.arccos(np.clip((np.repeat(centre, 8, axis=0) * subs).sum(axis=1), -1, 1))
    assert ang.max() <= 4.887e-3 / 2 * 1.01 and ang.max() > 0.5e-3


@pytest.mark.parametrize("name", list(PATTERNS))
def test_beams_per_frame_follow_the_point_rate(name, device):
    sensor = sensor_for(name, frame_rate_hz=20.0)
    sim = simulate_targets([TargetSpec(position=(30.0, 0.0, 3.0))], seconds=0.1, sensor=sensor, device=device)
    raw = sim.render(1, raw=True)
    beams = PATTERNS[name].points_per_s // 20
    assert len(raw["beam_times"]) == beams == sensor.beams_per_frame
    assert raw["beam_times"].max() < 1 / 20 and np.all(np.diff(raw["beam_times"]) > 0)
    # every sub-ray leaves from the sensor, in the pattern's field of view
    assert np.allclose(raw["origins"], sensor.position)
    far = np.asarray(sensor.position) + 10.0 * raw["directions"]
    assert sim.in_view(far).mean() > 0.95  # a beam footprint at the very edge may reach past it


def test_rosette18_is_the_default_and_matches_the_risley_formula(device):
    assert SensorConfig().model == "rosette18" and sensor_for("rosette18") == SensorConfig()
    sensor = SensorConfig(beam_samples=1, beam_divergence_mrad=0.0)
    sim = simulate_targets([TargetSpec()], seconds=0.2, sensor=sensor, device=device)
    raw = sim.render(1, raw=True)
    # independent numpy of a first-order Risley pair: deflections fov/4 rotating at the prism rates
    t = 0.1 + np.arange(sensor.beams_per_frame) / sensor.points_per_s
    wa, wb = (2 * math.pi * h for h in sensor.prism_hz)
    dy = math.radians(18.0) / 4 * (np.cos(wa * t) + np.cos(wb * t))
    dz = math.radians(18.0) / 4 * (np.sin(wa * t) + np.sin(wb * t))
    th = np.hypot(dy, dz)
    local = np.stack([np.cos(th), np.sin(th) / th * dy, np.sin(th) / th * dz], axis=1)
    assert np.allclose(raw["directions"], local @ sensor.rotation.T, atol=2e-4)


def test_in_view_of_a_spinning_head_and_an_ellipse():
    mid = sensor_for("mid360")
    pts = np.array([[10.0, 0, 1.5], [-10.0, 0, 1.5], [0, 10.0, 12.0], [0, 0, 11.5], [100.0, 0, 1.5], [0, 500.0, 1.5]])
    assert in_view(mid, pts).tolist() == [True, True, True, False, True, False]
    avia = sensor_for("avia", pitch_deg=0.0)
    pts = np.array([[10.0, 6.0, 1.5], [10.0, 8.0, 1.5], [-10.0, 0, 1.5]])
    assert in_view(avia, pts).tolist() == [True, False, False]


def test_unknown_sensor_model_is_an_input_error():
    with pytest.raises(InputError, match="model"):
        SensorConfig(model="velodyne")
    with pytest.raises(InputError, match="velodyne"):
        sensor_for("velodyne")
