"""score_tracks and match_faults on hand-countable cases, cross-checked with py-motmetrics directly."""

from __future__ import annotations

import motmetrics as mm
import numpy as np
import pytest

from liswarm.errors import InputError
from liswarm.eval.faults import match_faults
from liswarm.eval.mot import score_tracks


def _table(frames, ids, xyz, id_key="id"):
    xyz = np.asarray(xyz, float).reshape(-1, 3)
    return {"frame": np.asarray(frames), id_key: np.asarray(ids), "x": xyz[:, 0], "y": xyz[:, 1], "z": xyz[:, 2]}


def _two_objects(frames=10):
    f = np.repeat(np.arange(frames), 2)
    ids = np.tile([1, 2], frames)
    xyz = np.stack([np.repeat(np.arange(frames) * 0.5, 2), np.tile([0.0, 3.0], frames), np.full(2 * frames, 50.0)], 1)
    return f, ids, xyz


def test_perfect_hypothesis_scores_one():
    f, ids, xyz = _two_objects()
    m = score_tracks(_table(f, ids, xyz, "object_id"), _table(f, ids + 100, xyz, "track_id"))
    assert m["mota"] == 1.0 and m["idf1"] == 1.0 and m["id_switches"] == 0
    assert m["motp"] == 0.0 and m["hota"] == pytest.approx(1.0)
    assert m["gt_count"] == 20 and m["hyp_count"] == 20 and m["num_frames"] == 10


def test_swap_counts_two_switches_like_motmetrics():
    f, ids, xyz = _two_objects()
    hyp_ids = np.where(f >= 5, 3 - ids, ids)  # tracks swap objects at frame 5
    m = score_tracks(_table(f, ids, xyz), _table(f, hyp_ids, xyz))
    assert m["id_switches"] == 2
    assert m["mota"] == pytest.approx(1 - 2 / 20)
    assert m["idf1"] == pytest.approx(0.5)  # each track matches its object for half of the frames
    # the same through motmetrics by hand
    acc = mm.MOTAccumulator(auto_id=True)
    for k in range(10):
        sel = f == k
        acc.update(ids[sel], hyp_ids[sel], mm.distances.norm2squared_matrix(xyz[sel], xyz[sel], max_d2=1.0))
    ref = mm.metrics.create().compute(acc, metrics=["mota", "idf1", "num_switches"])
    assert m["mota"] == pytest.approx(ref["mota"].iloc[0]) and m["id_switches"] == ref["num_switches"].iloc[0]
    assert m["hota"] < 1.0


def test_motp_is_in_metres_and_gate_applies():
    f, ids, xyz = _two_objects()
    m = score_tracks(_table(f, ids, xyz), _table(f, ids, xyz + [0.3, 0.0, 0.4]), max_distance_m=1.0)
    assert m["motp"] == pytest.approx(0.5) and m["position_rmse_m"] == pytest.approx(0.5)
    far = score_tracks(_table(f, ids, xyz), _table(f, ids, xyz + [0.0, 0.0, 1.5]), max_distance_m=1.0)
    assert far["misses"] == 20 and far["false_positives"] == 20 and far["mota"] == pytest.approx(-1.0)


def test_missing_frames_and_extra_tracks():
    f, ids, xyz = _two_objects()
    keep = ~((ids == 2) & (f < 3))  # object 2 unreported for 3 frames
    hyp = _table(np.r_[f[keep], [4]], np.r_[ids[keep], [9]], np.r_[xyz[keep], [[100.0, 0, 0]]])
    m = score_tracks(_table(f, ids, xyz), hyp)
    assert m["misses"] == 3 and m["false_positives"] == 1
    assert m["mota"] == pytest.approx(1 - 4 / 20) and m["recall"] == pytest.approx(17 / 20)


def test_bad_tables_raise_input_error():
    f, ids, xyz = _two_objects()
    good = _table(f, ids, xyz)
    with pytest.raises(InputError, match="'id'"):
        score_tracks({k: v for k, v in good.items() if k != "id"}, good)
    with pytest.raises(InputError, match="'z'"):
        score_tracks(good, {k: v for k, v in good.items() if k != "z"})
    with pytest.raises(InputError, match="max_distance_m"):
        score_tracks(good, good, max_distance_m=0)


def test_match_faults_by_kind_window_and_place():
    injected = [
        {"time_s": 10.0, "kind": "fall", "x": 0, "y": 0, "z": 50},
        {"time_s": 20.0, "kind": "propeller", "x": 10, "y": 0, "z": 50},
        {"time_s": 30.0, "kind": "drift", "x": 20, "y": 0, "z": 50},
    ]
    detected = [
        {"time_s": 10.4, "kind": "fall", "x": 0, "y": 0, "z": 49, "track_id": 1},
        {"time_s": 12.0, "kind": "vanish", "x": 0, "y": 0, "z": 30, "track_id": 1},  # follow-up of track 1
        {"time_s": 20.3, "kind": "split", "x": 10, "y": 0, "z": 49, "track_id": 2},
        {"time_s": 30.9, "kind": "drift", "x": 21, "y": 0, "z": 50, "track_id": 3},  # too late
        {"time_s": 40.0, "kind": "freeze", "x": 0, "y": 0, "z": 50, "track_id": 4},  # false alarm
    ]
    r = match_faults(injected, detected, window_s=0.5, radius_m=5.0)
    assert (r["injected"], r["detected"], r["matched"], r["missed"]) == (3, 5, 2, 1)
    assert r["latency_s"] == pytest.approx([0.4, 0.3])
    assert r["false_alarms"] == 2 and r["unmatched_detected"] == [3, 4]
    assert r["by_kind"] == {"fall": [1, 1], "propeller": [1, 1], "drift": [1, 0]}
    # far away: no match
    assert match_faults(injected[:1], [{**detected[0], "x": 50}])["matched"] == 0
    with pytest.raises(InputError, match="kind"):
        match_faults([{"time_s": 1, "kind": "explode", "x": 0, "y": 0, "z": 0}], [])
