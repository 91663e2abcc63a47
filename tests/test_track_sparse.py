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
    tracker = Tracker.from_config(cfg)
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
    v_nb = np.median(prev.velocity[prev.track_id != new_id], axis=0)
    gain = cfg.birth_speed_mps**2 / (cfg.birth_speed_mps**2 + cfg.swarm_velocity_noise_mps**2)
    np.testing.assert_allclose(new.velocity, gain * v_nb, atol=1e-9)
    assert np.linalg.norm(v_nb) > 0.5  # the anchors really move
    # off by default: the same run without the prior leaves the newcomer at rest
    plain = Tracker.from_config(TrackConfig(birth_speed_mps=2.0, measurement_noise_m=0.05))
    for k in range(8):
        plain.update(Detections.from_arrays(anchors + speeds * 0.1 * k, time_s=0.1 * k), 0.1 * k)
    plain.update(Detections.from_arrays(np.r_[anchors + speeds * 0.8, lone], time_s=0.8), 0.8)
    out = plain.update(Detections.empty(), 0.9)
    np.testing.assert_allclose(max(out, key=lambda tr: tr.track_id).velocity, 0.0)


def test_swarm_prior_needs_enough_neighbours():
    cfg = TrackConfig(swarm_radius_m=3.0, swarm_min_neighbours=2, birth_speed_mps=2.0)
    tracker = Tracker.from_config(cfg)
    for k in range(8):  # one moving anchor far away from the newcomer
        tracker.update(Detections.from_arrays([[0.3 * k, 0, 30]], time_s=0.1 * k), 0.1 * k)
    tracker.update(Detections.from_arrays([[2.4, 0, 30], [0.0, 10.0, 30]], time_s=0.8), 0.8)
    out = tracker.update(Detections.empty(), 0.9)
    np.testing.assert_allclose(max(out, key=lambda tr: tr.track_id).velocity, 0.0)


def test_fill_gaps_table_interpolates_between_detections():
    tracker = Tracker.from_config(TrackConfig(max_missed_frames=20, measurement_noise_m=0.05))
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


# ---------------------------------------------------------------- fault knobs for sparse returns
from liswarm.config import FaultConfig  # noqa: E402
from liswarm.tracking import MotionFaultDetector, PlanFaultDetector, Track  # noqa: E402
from liswarm.tracking.fault_detector import shadowed, unlikely_gap  # noqa: E402
from synthetic_shows import SyntheticFault, make_show  # noqa: E402
from track_frames import track_frame  # noqa: E402


def _vanish_events(show, config):
    tracker = Tracker.from_config(TrackConfig(measurement_noise_m=0.15, max_missed_frames=80, tentative_max_missed=15))
    detector = MotionFaultDetector.from_config(config)
    events = []
    for t, det in zip(show.times, show.detections):
        events += detector.update(tracker.step(det, t))
    return [e for e in events if e.kind == "vanish"]


def test_vanish_miss_probability_keeps_sparse_gaps_quiet_but_finds_a_vanish():
    kw = dict(seconds=10.0, hold_s=60.0, formations=("wall",), miss_rate=0.7, noise_m=0.1, seed=3)
    quiet = make_show(30, **kw)
    assert len(_vanish_events(quiet, FaultConfig())) > 0  # 8 missed frames are routine at 30 % hits
    sparse = FaultConfig(vanish_miss_probability=1e-4)
    assert _vanish_events(quiet, sparse) == []
    fault = SyntheticFault(4.0, 12, "vanish")
    show = make_show(30, faults=[fault], **kw)
    found = _vanish_events(show, sparse)
    # the track that followed drone 12 before it vanished (nearest to it at 3.5 s)
    tracker = Tracker.from_config(TrackConfig(measurement_noise_m=0.15, max_missed_frames=80, tentative_max_missed=15))
    for t, det in zip(show.times[:36], show.detections[:36]):
        out = tracker.step(det, t)
    truth = show.truth[35]
    drone = truth["position"][list(truth["id"]).index(12)]
    own = out.track_id[np.argmin(np.linalg.norm(out.position - drone, axis=1))]
    assert [e.track_id for e in found] == [own]
    # rate before the gap ~0.3: (1 - 0.3)^n < 1e-4 needs about 26 missed frames
    assert 4.0 + 1.0 <= found[0].time_s <= 4.0 + 4.0


def test_unlikely_gap_is_the_geometric_tail():
    hits, age, misses = np.array([10, 10, 49, 3]), np.array([60, 70, 50, 130]), np.array([20, 30, 1, 100])
    expected = (1 - hits / (age - misses)) ** misses < 1e-3
    expected[2] = True  # always seen before: any miss is improbable
    np.testing.assert_array_equal(unlikely_gap(hits, age, misses, 1e-3), expected)


class _TwoSlots:
    """A static plan of two slots 1.85 m apart (a neighbour pair of a show)."""

    slots = np.array([[0.0, 150.0, 40.0], [1.85, 150.0, 40.0]])

    def positions(self, t):
        return self.slots.copy()


def _frame(ids, pos, *, misses=None, hits=20, age=20):
    n = len(ids)
    return [Track(int(i), "confirmed" if (misses is None or misses[k] == 0) else "lost", np.asarray(p, float),
                  np.zeros(3), "drone", 1.0, 1, hits, 0 if misses is None else int(misses[k]), age,
                  np.asarray(p, float)) for k, (i, p) in enumerate(zip(ids, pos))][:n]


@pytest.mark.parametrize("reclaim", [0.0, 0.5])
def test_drift_reclaim_takes_a_hop_onto_a_neighbour_slot_for_an_identity_change(reclaim):
    cfg = FaultConfig(drift_m=1.5, drift_reclaim_m=reclaim)
    detector = PlanFaultDetector.from_config(cfg, plan=_TwoSlots())
    slots = _TwoSlots.slots
    events = []
    for k in range(20):  # both drones on their slots
        events += detector.update(track_frame(_frame([0, 1], slots), 0.1 * k))
    for k in range(20, 40):  # track 1 gone, track 0 now follows drone 1 (a hop)
        events += detector.update(track_frame(_frame([0], slots[1:] + [0.05, 0, 0]), 0.1 * k))
    drifts = [e for e in events if e.kind == "drift"]
    assert (len(drifts) == 1) if reclaim == 0 else drifts == []


def test_drift_reclaim_still_reports_a_drift_into_open_sky():
    detector = PlanFaultDetector(_TwoSlots(), drift_m=1.5, drift_reclaim_m=0.5)
    slots = _TwoSlots.slots
    events = []
    for k in range(60):
        off = max(0.0, 0.1 * k - 2.0) * 1.0  # leaves its slot upwards at 1 m/s from t = 2 s
        events += detector.update(track_frame(_frame([0, 1], [slots[0] + [0, 0, off], slots[1]]), 0.1 * k))
    drifts = [e for e in events if e.kind == "drift"]
    assert len(drifts) == 1 and drifts[0].track_id == 0 and drifts[0].time_s <= 2.0 + 1.7


def test_shadowed_matches_point_to_ray_geometry(rng):
    lost = rng.uniform([150, -10, 30], [200, 10, 50], (20, 3))
    others = np.r_[rng.uniform([100, -10, 30], [220, 10, 50], (300, 3)), lost[:3] * 0.97]  # 3 certain occluders
    got = shadowed(lost, others, 0.8)
    want = np.zeros(len(lost), bool)
    for i, p in enumerate(lost):  # brute force: cross-product distance to the ray, nearer than p
        u = p / np.linalg.norm(p)
        for q in others:
            t = q @ u
            if 0 < t < np.linalg.norm(p) - 0.8 and np.linalg.norm(np.cross(q, u)) < 0.8:
                want[i] = True
    np.testing.assert_array_equal(got, want)
    assert want[:3].all() and not want.all()
    assert not shadowed(lost, np.zeros((0, 3)), 0.8).any()


def _lsa_round(rows, cols, cost, threshold):
    """Reference max-weight matching of one round: scipy on the dense matrix (non-edges weigh 0)."""
    from scipy.optimize import linear_sum_assignment

    if len(rows) == 0:
        return set()
    ur, uc = np.unique(rows), np.unique(cols)
    m = np.zeros((len(ur), len(uc)))
    m[np.searchsorted(ur, rows), np.searchsorted(uc, cols)] = np.minimum(cost - threshold, 0.0)
    r, c = linear_sum_assignment(m)
    return {(int(ur[i]), int(uc[j])) for i, j in zip(r, c) if m[i, j] < 0}


def test_cascade_assignment_is_two_optimal_rounds(rng):
    tracker = Tracker.from_config(TrackConfig(cascade_frames=3))
    n_tracks, n_dets = 40, 35
    tracker._ids = np.arange(n_tracks)
    tracker._misses = rng.integers(0, 7, n_tracks)
    pairs = {(int(r), int(c)) for r, c in zip(rng.integers(0, n_tracks, 150), rng.integers(0, n_dets, 150))}
    rows, cols = (np.array(x) for x in zip(*sorted(pairs)))
    cost = rng.uniform(-5, 10, len(rows))
    threshold = tracker._pair_threshold()
    got = set(zip(*(a.tolist() for a in tracker._assign(rows, cols, cost, n_dets))))
    fresh = tracker._misses[rows] < 3
    first = _lsa_round(rows[fresh], cols[fresh], cost[fresh], threshold)
    taken = {c for _, c in first}
    left = ~fresh & ~np.isin(cols, list(taken))
    want = first | _lsa_round(rows[left], cols[left], cost[left], threshold)
    assert got == want and len(want) > 10
    assert len({r for r, _ in got}) == len(got) and len({c for _, c in got}) == len(got)


@pytest.mark.parametrize("kw", [dict(swarm_radius_m=5.0, swarm_velocity_noise_mps=0.0),
                                dict(swarm_radius_m=5.0, swarm_min_neighbours=0),
                                dict(swarm_calm_noise_ratio=0.0), dict(swarm_calm_noise_ratio=1.5),
                                dict(cascade_frames=-1), dict(new_track_cost=-2.0)])
def test_bad_sparse_settings_raise_input_error(kw):
    with pytest.raises(InputError):
        Tracker.from_config(TrackConfig(**kw))


@pytest.mark.parametrize("speed, ratio", [(0.0, 0.25), (0.5, 0.5), (3.0, 1.0)])
def test_calm_swarm_scales_process_noise(speed, ratio):
    """Process noise of a track = process_noise * clip(|neighbours' velocity| / calm speed, floor, 1)."""
    cfg = TrackConfig(swarm_radius_m=6.0, swarm_calm_speed_mps=1.0, swarm_calm_noise_ratio=0.25,
                      measurement_noise_m=0.01, process_noise=2.0)
    tracker = Tracker.from_config(cfg)
    anchors = np.array([[0.0, 0, 30], [2.0, 0, 30], [0.0, 2, 30], [2.0, 2, 30]])
    for k in range(12):
        t = 0.1 * k
        tracker.update(Detections.from_arrays(anchors + [speed * t, 0, 0], time_s=t), t)
    v = np.array([tr.velocity for tr in tracker.tracks])
    tracker.update(Detections.empty(), 1.2)
    expected = 2.0 * np.clip(np.linalg.norm(np.median(v[[1, 2, 3]], axis=0)) / 1.0, 0.25, 1.0)
    assert tracker._q[0] == pytest.approx(expected)
    assert tracker._q[0] == pytest.approx(2.0 * ratio, abs=0.05)


def test_new_track_cost_sets_the_pair_threshold():
    assert Tracker.from_config(TrackConfig(new_track_cost=12.5))._pair_threshold() == 12.5
    cfg = TrackConfig()
    expected = cfg.gate_sigma**2 + 3 * np.log(2 * cfg.measurement_noise_m**2)
    assert Tracker.from_config(cfg)._pair_threshold() == pytest.approx(expected)


def _velocity_update(x, P, v, noise):
    """One textbook Kalman update of a [position, velocity] state (per axis) by a velocity measurement."""
    s = P[1, 1] + noise**2
    gain = P[:, 1] / s
    return x + gain[:, None] * (v - x[1])[None, :], P - np.outer(gain, P[1, :])


def test_cascade_refresh_gives_stale_tracks_this_frames_neighbour_velocities():
    cfg = TrackConfig(swarm_radius_m=5.0, swarm_velocity_noise_mps=0.8, swarm_fresh_frames=1, cascade_frames=2,
                      cascade_refresh=True, measurement_noise_m=0.05, gate_m=1.0)
    tracker = Tracker.from_config(cfg)
    anchors = np.array([[0.0, 0, 30], [2.0, 0, 30], [0.0, 2, 30]])
    stale = np.array([[1.0, 1.0, 30.0]])
    speed = np.array([1.0, 0.5, 0.0])
    for k in range(10):  # all four seen, then the fourth unseen for 4 frames
        t = 0.1 * k
        pts = anchors + speed * t if k >= 6 else np.r_[anchors, stale] + speed * t
        tracker.update(Detections.from_arrays(pts, time_s=t), t)
    s_idx = int(np.flatnonzero(tracker._misses >= 2)[0])
    x0, P0, t0 = tracker._x[s_idx].copy(), tracker._P[s_idx].copy(), tracker._t[s_idx]
    before = np.median(tracker._x[[i for i in range(4) if i != s_idx], 1], axis=0)
    t = 1.0
    speed2 = np.array([2.0, 0.5, 0.0])  # the swarm speeds up this frame
    out = tracker.step(Detections.from_arrays(anchors + speed * 0.9 + speed2 * 0.1, time_s=t), t)
    after = np.median(out.velocity[[i for i in range(4) if i != s_idx]], axis=0)
    x1, P1 = _velocity_update(x0, P0, before, 0.8)  # the frame-start prior
    x2, _ = _velocity_update(x1, P1, after, 0.8)  # and the refresh after round 1
    assert tracker._t[s_idx] == t0  # the stale track stayed unseen
    np.testing.assert_allclose(tracker._x[s_idx], x2, atol=1e-9)
    assert not np.allclose(before, after)


def test_masked_median_matches_nanmedian(rng):
    from liswarm.tracking.tracker import _masked_median

    values = rng.normal(size=(60, 9, 3))
    valid = rng.random((60, 9)) < 0.5
    valid[:, 0] = True
    np.testing.assert_allclose(_masked_median(values, valid),
                               np.nanmedian(np.where(valid[:, :, None], values, np.nan), axis=1))
