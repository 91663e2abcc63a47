"""Trajectory export: gap interpolation and Gaussian smoothing against NumPy/SciPy references."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.ndimage import gaussian_filter1d

from liswarm.errors import InputError
from liswarm.tracking.trajectory import export_trajectories, interpolate_gaps, smooth


def _rows(rng):
    """Two tracks; track 7 has detections at frames 0..4, 8, 9, 12 and a coasted row at 13."""
    frames_a = np.array([0, 1, 2, 3, 4, 5, 6, 8, 9, 12, 13])
    points_a = np.array([3, 2, 4, 1, 5, 0, 0, 2, 2, 6, 0])  # 5, 6 and 13 coasted
    frames_b = np.arange(3, 10)
    frame = np.r_[frames_a, frames_b]
    n = len(frame)
    return {
        "time_s": frame * 0.1,
        "frame": frame,
        "track_id": np.r_[np.full(len(frames_a), 7), np.full(len(frames_b), 2)],
        "x": rng.normal(size=n), "y": rng.normal(size=n), "z": rng.normal(size=n),
        "vx": np.zeros(n), "vy": np.zeros(n), "vz": np.zeros(n),
        "label": np.array(["drone"] * n), "score": np.ones(n),
        "points": np.r_[points_a, np.ones(len(frames_b), int)],
    }


def test_interpolation_equals_np_interp_over_detected_frames(rng):
    rows = _rows(rng)
    out = interpolate_gaps(rows)
    a = out["track_id"] == 7
    assert out["frame"][a].tolist() == list(range(0, 13))  # trailing coasted row 13 dropped
    det = (rows["track_id"] == 7) & (rows["points"] > 0)
    for axis in "xyz":
        np.testing.assert_allclose(out[axis][a], np.interp(np.arange(13), rows["frame"][det], rows[axis][det]))
    # measured rows are unchanged, filled rows have 0 points
    assert out["points"][a][[5, 6, 7, 10, 11]].tolist() == [0, 0, 0, 0, 0]
    b = out["track_id"] == 2
    np.testing.assert_allclose(out["x"][b], rows["x"][rows["track_id"] == 2])
    # sorted by track then frame
    assert out["track_id"].tolist() == sorted(out["track_id"].tolist())


def test_smoothing_equals_gaussian_filter1d_per_track(rng):
    rows = interpolate_gaps(_rows(rng))
    out = smooth(rows, 1.5)
    for tid in (2, 7):
        sel = out["track_id"] == tid
        ref = gaussian_filter1d(rows["y"][rows["track_id"] == tid], 1.5, mode="nearest")
        np.testing.assert_allclose(out["y"][sel], ref)
    # velocities follow the smoothed positions
    sel = out["track_id"] == 7
    np.testing.assert_allclose(out["vz"][sel], np.gradient(out["z"][sel], out["time_s"][sel]))


def test_smoothing_does_not_bridge_unfilled_gaps(rng):
    rows = _rows(rng)
    keep = rows["points"] > 0
    sparse = {k: v[keep] for k, v in rows.items()}
    out = smooth(sparse, 2.0)
    sel = (out["track_id"] == 7) & (out["frame"] <= 4)
    ref = gaussian_filter1d(sparse["x"][(sparse["track_id"] == 7) & (sparse["frame"] <= 4)], 2.0, mode="nearest")
    np.testing.assert_allclose(out["x"][sel], ref)


def test_export_is_interpolate_then_smooth(rng):
    rows = _rows(rng)
    ref = smooth(interpolate_gaps(rows), 1.0)
    out = export_trajectories(rows, sigma_frames=1.0)
    for name in ("frame", "track_id", "x", "y", "z", "vx"):
        np.testing.assert_allclose(out[name], ref[name])


def test_smoothing_reduces_noise_on_a_straight_line(rng):
    n = 200
    frame = np.arange(n)
    truth = 0.3 * frame
    rows = {"time_s": frame * 0.1, "frame": frame, "track_id": np.zeros(n, int),
            "x": truth + rng.normal(0, 0.15, n), "y": np.zeros(n), "z": np.zeros(n)}
    out = smooth(rows, 2.0)
    inner = slice(10, -10)
    assert np.std(out["x"][inner] - truth[inner]) < 0.6 * np.std(rows["x"][inner] - truth[inner])


def test_bad_rows_raise_input_error(rng):
    rows = _rows(rng)
    with pytest.raises(InputError, match="'z'"):
        interpolate_gaps({k: v for k, v in rows.items() if k != "z"})
    with pytest.raises(InputError, match="sigma"):
        smooth(rows, -1.0)
    with pytest.raises(InputError, match="lengths"):
        smooth({**rows, "x": rows["x"][:3]}, 1.0)
    with pytest.raises(InputError, match="dict"):
        smooth([1, 2, 3], 1.0)
