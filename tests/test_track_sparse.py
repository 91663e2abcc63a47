"""Sparse returns (a far show): swarm velocity prior, gap-filled tables, static-clutter fragments."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.distance import cdist

from liswarm.config import TrackConfig
from liswarm.errors import InputError
from liswarm.stages.clutter import near_clutter
from liswarm.tracking import Detections, Tracker
from liswarm.tracking.trajectory import interpolate_gaps


def test_swarm_prior_is_a_kalman_velocity_update():
    """A new track beside confirmed ones takes their median velocity, weighted like a Kalman gain."""
    cfg = TrackConfig(swarm_radius_m=5.0, swarm_velocity_noise_mps=0.8, birth_speed_mps=2.0, swarm_min_neighbours=2,
                      measurement_noise_m=0.05)
    tracker = Tracker(cfg)
    anchors = np.array([[0.0, 0, 30], [2.0, 0, 30], [0.0, 2, 30]])
    speeds = np.array([[1.0, 0, 0], [1.5, 0.5, 0], [2.5, -0.5, 0.2]])
    for k in range(8):
        t = 0.1 * k
        tracker.update(Detections.from_arrays(anchors + speeds * t, time_s=t), t)
    t = 0.8
    lone = np.array([[1.0, 1.0, 30.0]])  # the new drone: between the three
    tracker.update(Detections.from_arrays(np.r_[anchors + speeds * t, lone], time_s=t), t)
    new_id = max(tr.track_id for tr in tracker.tracks)
    t = 0.9  # nobody detected: the new track is only predicted, after its swarm update
    out = tracker.update(Detections.empty(), t)
    new = [tr for tr in out if tr.track_id == new_id][0]
    # the median was taken over the anchors' velocities as they stood before this frame
    prev = tracker._history[-2]
    v_nb = np.median(prev["velocity"][prev["track_id"] != new_id], axis=0)
    gain = cfg.birth_speed_mps**2 / (cfg.birth_speed_mps**2 + cfg.swarm_velocity_noise_mps**2)
    np.testing.assert_allclose(new.velocity, gain * v_nb, atol=1e-9)
    assert np.linalg.norm(v_nb) > 0.5  # the anchors really move
    # off by default: the same run without the prior leaves the newcomer at rest
    plain = Tracker(TrackConfig(birth_speed_mps=2.0, measurement_noise_m=0.05))
    for k in range(8):
        plain.update(Detections.from_arrays(anchors + speeds * 0.1 * k, time_s=0.1 * k), 0.1 * k)
    plain.update(Detections.from_arrays(np.r_[anchors + speeds * 0.8, lone], time_s=0.8), 0.8)
    out = plain.update(Detections.empty(), 0.9)
    np.testing.assert_allclose(max(out, key=lambda tr: tr.track_id).velocity, 0.0)


def test_swarm_prior_needs_enough_neighbours():
    cfg = TrackConfig(swarm_radius_m=3.0, swarm_min_neighbours=2, birth_speed_mps=2.0)
    tracker = Tracker(cfg)
    for k in range(8):  # one moving anchor far away from the newcomer
        tracker.update(Detections.from_arrays([[0.3 * k, 0, 30]], time_s=0.1 * k), 0.1 * k)
    tracker.update(Detections.from_arrays([[2.4, 0, 30], [0.0, 10.0, 30]], time_s=0.8), 0.8)
    out = tracker.update(Detections.empty(), 0.9)
    np.testing.assert_allclose(max(out, key=lambda tr: tr.track_id).velocity, 0.0)


def test_fill_gaps_table_interpolates_between_detections():
    tracker = Tracker(TrackConfig(max_missed_frames=20, measurement_noise_m=0.05))
    seen = [k for k in range(30) if k < 6 or 12 <= k < 20]
    for k in range(30):
        t = 0.1 * k
        det = Detections.from_arrays([[1.0 * t, 0.0, 25.0]], time_s=t) if k in seen else Detections.empty()
        tracker.update(det, t)
    plain = tracker.table()
    filled = tracker.table(fill_gaps=True)
    reference = interpolate_gaps(plain)
    for name in ("frame", "track_id", "x", "y", "z"):
        np.testing.assert_allclose(filled[name], reference[name])
    # the gap 6..11 lies on the line between the detected rows at frames 5 and 12
    x5, x12 = (plain["x"][plain["frame"] == f][0] for f in (5, 12))
    gap = (filled["frame"] > 5) & (filled["frame"] < 12)
    np.testing.assert_allclose(filled["x"][gap], x5 + (x12 - x5) * (filled["frame"][gap] - 5) / 7)
    assert filled["frame"].max() == 19  # coasting after the last detection is dropped
    assert plain["frame"].max() == 29
    assert (filled["points"][gap] == 0).all()


def test_near_clutter_matches_brute_force(rng):
    centroid = rng.uniform(-30, 30, (200, 3))
    extent = np.where(rng.random((200, 1)) < 0.1, rng.uniform(1.0, 6.0, (200, 3)), rng.uniform(0, 0.3, (200, 3)))
    got = near_clutter(centroid, extent, clutter_extent_m=0.8, radius_m=4.0)
    wide = extent.max(1) > 0.8
    near = (cdist(centroid, centroid[wide]) < 4.0).any(axis=1)
    np.testing.assert_array_equal(got, wide | near)
    assert got.any() and not got.all()
    np.testing.assert_array_equal(near_clutter(centroid, extent, clutter_extent_m=0.8, radius_m=0.0), wide)
    assert near_clutter(np.zeros((0, 3)), np.zeros((0, 3)), clutter_extent_m=0.8, radius_m=4.0).shape == (0,)


@pytest.mark.parametrize("kw", [dict(clutter_extent_m=0.0, radius_m=4.0), dict(clutter_extent_m=0.8, radius_m=-1.0)])
def test_near_clutter_bad_settings(kw):
    with pytest.raises(InputError):
        near_clutter(np.zeros((2, 3)), np.zeros((2, 3)), **kw)


def test_near_clutter_shape_mismatch():
    with pytest.raises(InputError):
        near_clutter(np.zeros((2, 3)), np.zeros((3, 3)), clutter_extent_m=0.8, radius_m=4.0)
