"""Tracker: Kalman filter against a textbook per-track filter, assignment against scipy, id keeping."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import linear_sum_assignment
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from liswarm.config import TrackConfig
from liswarm.errors import InputError
from liswarm.eval.mot import score_tracks
from liswarm.tracking import Detections, Tracker
from liswarm.tracking.assign import assign_components, assign_dense
from liswarm.tracking.tracker import _pairs_within
from liswarm.tracking.models import get_cost, get_motion_model
from synthetic_shows import make_show


def _run(frames, config=None, dt=0.1):
    """frames: list of position arrays [n, 3] (measured at the frame start). Returns tracker, outputs."""
    tracker = Tracker.from_config(config)
    outs = [tracker.update(Detections.from_arrays(p, time_s=k * dt), k * dt) for k, p in enumerate(frames)]
    return tracker, outs


def _ids_of_truth(outs, truth_frames, radius=0.5):
    """For each truth object: the set of ids of the confirmed track nearest to it, over all frames."""
    ids = {}
    for out, truth in zip(outs, truth_frames):
        conf = [t for t in out if t.state != "tentative"]
        for obj, p in enumerate(truth):
            dist = [np.linalg.norm(t.position - p) for t in conf]
            if dist and min(dist) < radius:
                ids.setdefault(obj, set()).add(conf[int(np.argmin(dist))].track_id)
    return ids


def test_constant_velocity_filter_matches_textbook_kalman(rng):
    """Batched per-axis filter == a plain 6-state Kalman filter run track by track."""
    cfg = TrackConfig(process_noise=1.5, measurement_noise_m=0.2, gate_m=50.0, gate_sigma=100.0)
    truth0 = rng.uniform(-20, 20, (4, 3)) * [1, 1, 0] + [0, 0, 50]
    vel = rng.uniform(-3, 3, (4, 3))
    times = np.cumsum(rng.uniform(0.05, 0.15, 12))
    tracker = Tracker.from_config(cfg)
    meas = []
    for t in times:
        z = truth0 + vel * t + rng.normal(0, 0.2, (4, 3))
        meas.append(z)
        tracker.update(Detections.from_arrays(z, time_s=t), t)
    # reference: explicit 6x6 matrices, one track at a time
    q, r, v0 = cfg.process_noise, cfg.measurement_noise_m**2, cfg.birth_speed_mps**2
    H = np.hstack([np.eye(3), np.zeros((3, 3))])
    for obj in range(4):
        x = np.r_[meas[0][obj], np.zeros(3)]
        P = np.diag([r] * 3 + [v0] * 3)
        for k in range(1, len(times)):
            dt = times[k] - times[k - 1]
            F = np.eye(6)
            F[:3, 3:] = dt * np.eye(3)
            Q = q * np.block([[dt**3 / 3 * np.eye(3), dt**2 / 2 * np.eye(3)], [dt**2 / 2 * np.eye(3), dt * np.eye(3)]])
            x, P = F @ x, F @ P @ F.T + Q
            S = H @ P @ H.T + r * np.eye(3)
            K = P @ H.T @ np.linalg.inv(S)
            x = x + K @ (meas[k][obj] - H @ x)
            P = (np.eye(6) - K @ H) @ P
        track = [t for t in tracker.tracks if t.track_id == obj][0]
        np.testing.assert_allclose(track.position, x[:3], atol=1e-9)
        np.testing.assert_allclose(track.velocity, x[3:], atol=1e-9)


def test_motion_model_matrices_closed_form():
    cv = get_motion_model("constant_velocity")
    dt = np.array([0.1, 0.5])
    np.testing.assert_allclose(cv.transition(dt)[1], [[1, 0.5], [0, 1]])
    np.testing.assert_allclose(cv.noise(dt, 2.0)[1], 2.0 * np.array([[0.5**3 / 3, 0.5**2 / 2], [0.5**2 / 2, 0.5]]))
    ca = get_motion_model("constant_acceleration")
    np.testing.assert_allclose(ca.transition(dt)[1], [[1, 0.5, 0.125], [0, 1, 0.5], [0, 0, 1]])
    Q = ca.noise(np.array([1.0]), 1.0)[0]
    np.testing.assert_allclose(Q, [[1 / 20, 1 / 8, 1 / 6], [1 / 8, 1 / 3, 1 / 2], [1 / 6, 1 / 2, 1]])


def test_component_assignment_equals_global_linear_sum_assignment(rng):
    for trial in range(20):
        n, m = rng.integers(1, 40, 2)
        dense = np.where(rng.random((n, m)) < 0.08, rng.uniform(0, 10, (n, m)), np.inf)
        rows, cols = np.nonzero(np.isfinite(dense))
        got_r, got_c = assign_components(rows, cols, dense[rows, cols], n, m)
        big = 1e6
        ref_r, ref_c = linear_sum_assignment(np.where(np.isfinite(dense), dense, big))
        ok = np.isfinite(dense[ref_r, ref_c])
        assert len(got_r) == ok.sum()  # same number of gated pairs
        assert len(set(got_r)) == len(got_r) and len(set(got_c)) == len(got_c)
        np.testing.assert_allclose(dense[got_r, got_c].sum(), dense[ref_r[ok], ref_c[ok]].sum())
        # max-weight mode: weights threshold - cost, unpaired ends free (LSA with 0 for non-edges)
        thr = 6.0
        got_r, got_c = assign_components(rows, cols, dense[rows, cols], n, m, threshold=thr)
        weight = np.where(np.isfinite(dense) & (dense < thr), dense - thr, 0.0)
        ref_r, ref_c = linear_sum_assignment(weight)
        assert np.all(dense[got_r, got_c] < thr)
        assert len(set(got_r)) == len(got_r) and len(set(got_c)) == len(got_c)
        np.testing.assert_allclose((dense[got_r, got_c] - thr).sum(), weight[ref_r, ref_c].sum())


def test_bulk_solved_components_equal_one_solver_call_each(rng):
    # many small components (chains of tracks and detections), solved in bulk by scoring every
    # matching, must pick what a solver call per component picks; integer costs tie often, and
    # ties must go to the solver (stars and 2 x 2 components keep their own rules)
    for trial in range(40):
        n = int(rng.integers(20, 120))
        rows = np.repeat(np.arange(n), rng.integers(1, 3, n))
        cols = np.clip(rows + rng.integers(-1, 2, len(rows)), 0, n - 1)
        rows, cols = np.unique(np.c_[rows, cols], axis=0).T
        cost = rng.integers(0, 3, len(rows)).astype(float) if trial % 2 else rng.normal(0, 2, len(rows))
        for thr in (None, 1.5):
            got_r, got_c = assign_components(rows, cols, cost, n, n, threshold=thr)
            keep = np.ones(len(rows), bool) if thr is None else cost < thr
            r, c, k = rows[keep], cols[keep], cost[keep]
            _, label = connected_components(
                coo_matrix((np.ones(len(r)), (r, c + n)), shape=(2 * n, 2 * n)), directed=False)
            want = []
            for g in np.unique(label[r]):
                e = label[r] == g
                nr, nc = len(np.unique(r[e])), len(np.unique(c[e]))
                simple = min(nr, nc) == 1 or (nr, nc) == (2, 2)  # stars and 2 x 2: rules of their own
                want.append(assign_components(r[e], c[e], k[e], n, n, threshold=thr) if simple else
                            assign_dense(r[e], c[e], k[e], threshold=thr))
            want_r = np.concatenate([w[0] for w in want]) if want else np.zeros(0, np.int64)
            want_c = np.concatenate([w[1] for w in want]) if want else np.zeros(0, np.int64)
            order = np.argsort(want_r)
            np.testing.assert_array_equal(got_r, want_r[order])
            np.testing.assert_array_equal(got_c, want_c[order])


def test_gate_pairs_equal_brute_force(rng):
    # per-track search radii (the gate plus the track's own speed times the spread of the
    # detection times): every detection within it, none outside, sorted by (track, detection)
    points = rng.uniform(0, 20, (400, 3))
    centres = np.r_[points[:300] + rng.normal(0, 0.5, (300, 3)), rng.uniform(0, 20, (100, 3))]
    radius = 1.0 + rng.exponential(0.3, len(centres))
    rows, cols = _pairs_within(points, centres, radius)
    d = np.linalg.norm(centres[:, None] - points[None], axis=2)
    want_r, want_c = np.nonzero(d < radius[:, None])
    np.testing.assert_array_equal(rows, want_r)
    np.testing.assert_array_equal(cols, want_c)
    assert np.bincount(rows).max() > 3  # some tracks have more detections than the first lookup


def test_crossing_targets_keep_their_ids(rng):
    # two drones cross with 0.4 m of closest approach, 2 cm of noise; a third crosses both later
    frames, truth = [], []
    for k in range(60):
        t = k * 0.1
        p = np.array([[-6 + 2 * t, 0, 50], [6 - 2 * t, 0.0, 50.4], [3 * np.cos(t), 3 * np.sin(t), 50.2]])
        truth.append(p)
        frames.append(p + rng.normal(0, 0.01, p.shape))
    _, outs = _run(frames, TrackConfig(measurement_noise_m=0.01))
    ids = _ids_of_truth(outs, truth)
    assert len(ids[0]) == 1 and len(ids[1]) == 1 and ids[0] != ids[1]


def test_gap_is_coasted_and_id_kept(rng):
    frames, truth = [], []
    for k in range(50):
        p = np.array([[1.0 * k * 0.1, 0, 60], [0, 2.0, 60 + 0.5 * k * 0.1]])
        truth.append(p)
        z = p + rng.normal(0, 0.05, p.shape)
        frames.append(z[1:] if 20 <= k < 26 else z)  # drone 0 unseen for 6 frames
    cfg = TrackConfig(measurement_noise_m=0.05)
    _, outs = _run(frames, cfg)
    ids = _ids_of_truth(outs, truth)
    assert len(ids[0]) == 1 and len(ids[1]) == 1
    during = [t for t in outs[23] if t.track_id in ids[0]]
    assert during and during[0].state == "lost" and during[0].misses == 4
    assert np.linalg.norm(during[0].position - truth[23][0]) < 0.2  # coasted on its velocity


def test_births_and_deaths_follow_the_lifecycle(rng):
    cfg = TrackConfig(confirm_hits=3, max_missed_frames=4)
    frames = [np.zeros((0, 3))] * 5 + [np.array([[0.0, 0, 40]])] * 10 + [np.zeros((0, 3))] * 10
    _, outs = _run(frames, cfg)
    states = [[t.state for t in out] for out in outs]
    assert states[4] == [] and states[5] == ["tentative"] and states[6] == ["tentative"]
    assert states[7] == ["confirmed"]
    assert states[15] == ["lost"] and states[18] == ["lost"]  # coasting 1..4 frames
    assert states[19] == []  # deleted after max_missed_frames
    assert outs[10][0].hits == 6 and outs[10][0].age == 6


def test_one_shot_clutter_never_confirms(rng):
    frames = [rng.uniform(-50, 50, (20, 3)) for _ in range(30)]
    tracker, _ = _run(frames)
    table = tracker.table()
    assert len(table["track_id"]) == 0


def test_two_drones_30cm_apart_at_50m_stay_two_tracks(rng):
    frames, truth = [], []
    for k in range(100):
        t = k * 0.1
        centre = np.array([2 * np.sin(0.3 * t), 50.0, 20 + 0.5 * t])
        p = np.stack([centre, centre + [0.3, 0, 0]])
        truth.append(p)
        frames.append(p + rng.normal(0, 0.03, p.shape))  # ~3 cm centroid noise at 50 m
    _, outs = _run(frames, TrackConfig(measurement_noise_m=0.03))
    ids = _ids_of_truth(outs, truth, radius=0.1)
    assert len(ids[0]) == 1 and len(ids[1]) == 1 and ids[0] != ids[1]
    assert all(len([t for t in out if t.state == "confirmed"]) == 2 for out in outs[5:])


def test_show_with_misses_scores_against_motmetrics():
    show = make_show(60, seconds=12, miss_rate=0.1, noise_m=0.15, hold_s=2, seed=4)
    tracker = Tracker.from_config(TrackConfig(measurement_noise_m=0.15))
    for t, det in zip(show.times, show.detections):
        tracker.update(det, t)
    m = score_tracks(show.truth_table(), tracker.table(), max_distance_m=1.0, hota=False)
    assert m["mota"] >= 0.995 and m["idf1"] >= 0.99 and m["id_switches"] == 0
    assert m["motp"] < 0.2


def test_measurement_time_and_frame_time_differ():
    # measured 60 ms after the frame start; the report must be the position at the frame start
    tracker = Tracker.from_config(TrackConfig(measurement_noise_m=0.01))
    for k in range(30):
        t = k * 0.1
        tracker.update(Detections.from_arrays([[5.0 * (t + 0.06), 0, 30]], time_s=t + 0.06), t)
    track = tracker.tracks[0]
    assert abs(track.position[0] - 5.0 * 2.9) < 0.02 and abs(track.velocity[0] - 5.0) < 0.05


def test_class_vote_is_score_weighted_over_history():
    tracker = Tracker()
    labels = ["drone"] * 5 + ["bird"] * 3 + ["unknown"] * 3
    scores = [0.9] * 5 + [0.6] * 3 + [1.0] * 3
    for k, (lab, sc) in enumerate(zip(labels, scores)):
        tracker.update(Detections.from_arrays([[0, 0, 20.0]], time_s=k * 0.1, label=lab, score=sc), k * 0.1)
    track = tracker.tracks[0]
    assert track.label == "drone"
    assert track.score == pytest.approx(4.5 / (4.5 + 1.8))
    only_unknown = Tracker()
    only_unknown.update(Detections.from_arrays([[0, 0, 20.0]], label="unknown"), 0.0)
    assert only_unknown.tracks[0].label == "unknown"


def test_table_columns_and_backfill(rng):
    frames = [np.array([[0.1 * k, 0, 20.0]]) for k in range(6)]
    tracker, _ = _run(frames)
    tab = tracker.table()
    assert list(tab) == ["time_s", "frame", "track_id", "x", "y", "z", "vx", "vy", "vz", "label", "score", "points"]
    assert tab["frame"].tolist() == list(range(6))  # tentative frames of a confirmed track included
    assert tracker.table(backfill=False)["frame"].tolist() == [2, 3, 4, 5]


def test_bad_names_and_inputs_raise_input_error():
    with pytest.raises(InputError, match="constant_velocity"):
        Tracker.from_config(TrackConfig(motion_model="kalman9000"))
    with pytest.raises(InputError, match="mahalanobis"):
        Tracker.from_config(TrackConfig(cost="iou"))
    with pytest.raises(InputError, match="gate_m"):
        Tracker.from_config(TrackConfig(gate_m=0.0))
    with pytest.raises(InputError, match="label"):
        Detections.from_arrays([[0, 0, 0]], label="plane")
    with pytest.raises(InputError, match="time_s"):
        Detections.from_arrays([[0, 0, 0], [1, 1, 1]], time_s=[0.0, 1.0, 2.0])
    with pytest.raises(InputError, match="'z'"):
        Detections.from_rows([{"x": 1.0, "y": 2.0}])
    with pytest.raises(InputError, match="time_s"):
        Detections.from_arrays([[0, 0, 0]], time_s=np.nan)
    with pytest.raises(InputError, match="position"):
        Detections.from_arrays([[0, np.inf, 0]])
    with pytest.raises(InputError, match="Detections"):
        Tracker().update(np.zeros((2, 3)), 0.0)
    with pytest.raises(InputError, match="state"):
        Tracker().table(states=("dead",))
    assert get_cost("euclidean")(np.array([4.0]), np.array([1.0]))[0] == 4.0


def test_detections_helpers():
    assert len(Detections.empty()) == 0
    det = Detections.from_rows([{"x": 1, "y": 2, "z": 3, "label": "bird", "score": 0.5, "points": 7}], time_s=1.5)
    assert det.position.tolist() == [[1, 2, 3]] and det.label[0] == "bird" and det.points[0] == 7
    assert det.time_s[0] == 1.5 and det.cluster[0] == 0


def test_other_motion_models_track_too(rng):
    for name in ("constant_position", "constant_acceleration"):
        frames = [np.array([[0.5 * k * 0.1, 0, 20.0]]) + rng.normal(0, 0.02, (1, 3)) for k in range(30)]
        tracker, outs = _run(frames, TrackConfig(motion_model=name, measurement_noise_m=0.02))
        assert len({t.track_id for out in outs for t in out}) == 1
