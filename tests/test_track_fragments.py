"""One object, one track: fragments of one airframe join; two close drones and a falling rotor do not."""

from __future__ import annotations

import numpy as np

from liswarm.config import TrackConfig
from liswarm.tracking import Detections, Tracker, make_fault_detector
from liswarm.tracking.fragments import fragment_groups, join_fragments
from synthetic_shows import SyntheticFault, make_show


def _box(centre, size):
    c, h = np.asarray(centre, float), np.asarray(size, float) / 2
    return c - h, c + h


def _boxes(items):
    lo, hi = zip(*(_box(c, s) for c, s in items))
    return np.array(lo), np.array(hi)


def test_groups_equal_brute_force_over_every_partition_rule(rng):
    # random small boxes: two clusters share a group exactly when a chain of pairs whose joint
    # box fits links them and the whole group's box fits (else its members stay apart)
    lo = rng.uniform(0, 4, (30, 3))
    hi = lo + rng.uniform(0.05, 0.4, (30, 3))
    group = fragment_groups(lo, hi, airframe_max_m=1.0)
    fits = lambda idx: np.all(hi[idx].max(0) - lo[idx].min(0) <= 1.0)  # noqa: E731
    adj = np.array([[i != j and fits([i, j]) for j in range(30)] for i in range(30)])
    label = np.arange(30)
    for _ in range(30):  # brute-force connected components
        for i, j in zip(*np.nonzero(adj)):
            label[i] = label[j] = min(label[i], label[j])
    for g in np.unique(label):
        members = np.flatnonzero(label == g)
        if fits(members):
            assert len(np.unique(group[members])) == 1
            assert not np.isin(np.flatnonzero(group == group[members[0]]), members, invert=True).any()
        else:
            assert len(np.unique(group[members])) == len(members)


def test_split_drone_joins_and_two_drones_30cm_apart_stay_two():
    # one 0.4 m drone at 50 m split in two clusters 0.6 m apart (centres), just over eps
    lo, hi = _boxes([((50.0, 0.0, 20.0), (0.15, 0.15, 0.1)), ((50.0, 0.6, 20.0), (0.15, 0.2, 0.1))])
    assert fragment_groups(lo, hi, airframe_max_m=1.0).tolist() == [0, 0]
    # two 0.4 m drones with a 30 cm gap: their joint box (1.1 m) is wider than any airframe
    lo, hi = _boxes([((50.0, 0.0, 20.0), (0.4, 0.4, 0.2)), ((50.0, 0.7, 20.0), (0.4, 0.4, 0.2))])
    assert fragment_groups(lo, hi, airframe_max_m=1.0).tolist() == [0, 1]
    # a chain of three 0.3 m boxes 0.35 m apart: each pair fits, the whole (1.6 m) does not
    lo, hi = _boxes([((0.0, 0.65 * k, 0.0), (0.3, 0.3, 0.3)) for k in range(3)])
    assert fragment_groups(lo, hi, airframe_max_m=1.0).tolist() == [0, 1, 2]


def test_join_weights_by_points():
    lo, hi = _boxes([((0.0, 0.0, 0.0), (0.2, 0.2, 0.2)), ((0.0, 0.6, 0.0), (0.1, 0.1, 0.1)),
                     ((9.0, 0.0, 0.0), (0.2, 0.2, 0.2))])
    rows = join_fragments(np.array([0, 0, 1]), count=np.array([3, 1, 5]),
                          centroid=np.array([[0.0, 0.0, 0.0], [0.0, 0.6, 0.0], [9.0, 0.0, 0.0]]),
                          time_s=np.array([1.0, 1.4, 1.0]), bbox_min=lo, bbox_max=hi,
                          label=np.array(["drone", "unknown", "bird"]), score=np.array([0.9, 0.2, 0.8]),
                          cluster=np.array([4, 7, 9]))
    np.testing.assert_allclose(rows["position"][0], [0.0, 0.15, 0.0])
    np.testing.assert_allclose(rows["time_s"], [1.1, 1.0])
    np.testing.assert_allclose(rows["size"][0], [0.2, 0.75, 0.2])
    assert rows["points"].tolist() == [4, 5] and rows["label"].tolist() == ["drone", "bird"]
    assert rows["cluster"].tolist() == [4, 9]


def _joined(det: Detections, sizes: np.ndarray) -> Detections:
    lo, hi = det.position - sizes / 2, det.position + sizes / 2
    rows = join_fragments(fragment_groups(lo, hi, airframe_max_m=1.0), count=det.points, centroid=det.position,
                          time_s=det.time_s, bbox_min=lo, bbox_max=hi, label=det.label, score=det.score,
                          cluster=det.cluster)
    return Detections(**rows)


def test_split_drone_gives_one_track_over_a_run(rng):
    tracker = Tracker(confirm_hits=2)
    for k in range(30):
        centre = np.array([50.0, 0.1 * k, 20.0])
        parts = centre + np.array([[0.0, -0.3, 0.0], [0.0, 0.3, 0.0]]) + rng.normal(0, 0.02, (2, 3))
        det = Detections.from_arrays(parts, time_s=0.1 * k, points=np.array([2, 2]))
        frame = tracker.step(_joined(det, np.full((2, 3), 0.15)), 0.1 * k)
    assert len(frame) == 1 and frame.hits[0] == 30


def test_propeller_breaking_off_still_gives_a_split():
    fault = SyntheticFault(5.0, 12, "propeller")
    show = make_show(40, faults=[fault], seconds=12.0, hold_s=2.0, miss_rate=0.1, noise_m=0.15, seed=1)
    tracker = Tracker.from_config(TrackConfig(measurement_noise_m=0.15))
    detector = make_fault_detector(None, plan=None)
    events = []
    for t, det in zip(show.times, show.detections):
        sizes = np.full((len(det), 3), 0.4)  # every detection as big as a drone (a rotor is smaller)
        events += detector.update(tracker.step(_joined(det, sizes), t))
    splits = [e for e in events if e.kind == "split" and fault.time_s - 0.2 <= e.time_s <= fault.time_s + 1.0]
    assert len(splits) == 1
