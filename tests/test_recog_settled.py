"""Settled labels: the network runs only on clusters whose label has not settled; the labels are
those a full classification gives while the answer holds, and follow it when it changes."""

from __future__ import annotations

import numpy as np

from liswarm.config import AccumulateConfig, ClassifyConfig
from liswarm.recognition.settled import SettledLabels
from liswarm.stages.accumulate import Accumulator

from detections import detection


class _RuleClassifier:
    """Labels a cluster by the side of a plane its centroid lies on; records what it was given."""

    def __init__(self):
        self.flip_x = 50.0
        self.seen = []
        self.centroids = []  # per call: the centroids of the clusters it classified

    def predict(self, samples):
        self.seen.append(len(samples))
        self.centroids.append(np.asarray(samples.centroid))
        drone = np.asarray(samples.centroid)[:, 0] < self.flip_x
        labels = np.where(drone, "drone", "bird").astype("<U7")
        labels[np.asarray(samples.point_total) < 3] = "unknown"
        scores = np.where(labels == "unknown", 0.0, 0.97).astype(np.float32)
        return labels, scores


def _frame(rng, centres, counts):
    pts = np.concatenate([c + rng.normal(0, 0.05, (k, 3)) for c, k in zip(centres, counts)]).astype(np.float32)
    labels = np.concatenate([np.full(k, i) for i, k in enumerate(counts)]).astype(np.int32)
    perm = rng.permutation(len(labels))  # cluster numbering changes from frame to frame
    relabel = rng.permutation(len(centres))
    return pts[perm], np.full(len(pts), 40.0, np.float32), relabel[labels[perm]]


def _run(frames, cfg, clf, device="cpu"):
    acc = Accumulator.from_config(AccumulateConfig(), device=device)
    settled = SettledLabels.from_config(cfg, depth=acc.depth)
    out = []
    for f, (pts, refl, lab) in enumerate(frames):
        samples = acc.update(detection(pts, refl, lab, device=device), 0.1 * f)
        labels, scores = settled.predict(clf, samples, *acc.predecessors())
        out.append((np.asarray(samples.centroid)[:, 0].round(0), labels, scores, settled.reused))
    return out


def test_settled_clusters_skip_the_network_and_keep_their_labels(device, rng):
    centres = np.c_[rng.uniform(20, 80, 40), rng.uniform(-15, 15, 40), rng.uniform(5, 30, 40)]
    counts = rng.integers(3, 12, 40)
    centres[0], counts[0] = (30.0, 0.0, 10.0), 1  # one frame accumulated at 30 m: "unknown" every frame
    frames = [_frame(rng, centres, counts) for _ in range(25)]
    cfg = ClassifyConfig(settled_frames=3, settled_recheck_frames=7)
    clf, full = _RuleClassifier(), _RuleClassifier()
    got = _run(frames, cfg, clf, device)
    want = _run(frames, ClassifyConfig(settled_frames=0), full, device)
    for (xa, la, sa, _), (xb, lb, sb, reused) in zip(got, want):
        np.testing.assert_array_equal(xa, xb)
        np.testing.assert_array_equal(la, lb)  # the same labels as classifying every frame
        np.testing.assert_array_equal(sa, sb)
        assert reused == 0
    known = 39
    # frames 0-2 build the streak; from frame 3 on each known cluster keeps its label and is
    # classified again once every 7 frames, the clusters' rechecks spread over the 7 frames
    assert clf.seen[:3] == [40, 40, 40]
    assert full.seen == [40] * 25
    classified = {i: [] for i in range(40)}
    for f, cents in enumerate(clf.centroids):
        for c in cents:
            classified[int(np.argmin(np.linalg.norm(centres - c, axis=1)))].append(f)
    assert classified[0] == list(range(25))  # the "unknown" cluster: every frame
    for i in range(1, 40):
        later = np.asarray(classified[i][3:])
        assert classified[i][:3] == [0, 1, 2] and len(later) >= 3 and (np.diff(later) == 7).all(), classified[i]
        assert later[0] <= 3 + 7 - 1
    per_frame = np.asarray(clf.seen[3:]) - 1
    assert per_frame.sum() == sum(len(classified[i]) - 3 for i in range(1, 40))
    assert per_frame.max() <= -(-known // 7) + 1  # spread: about a seventh per frame, no frame of all
    assert all(r[3] == 40 - 1 - n for r, n in zip(got[3:], per_frame))  # the rest kept their label


def test_a_changed_answer_is_taken_within_the_recheck_period(device, rng):
    centres = np.c_[rng.uniform(20, 80, 30), rng.uniform(-15, 15, 30), rng.uniform(5, 30, 30)]
    counts = np.full(30, 8)
    frames = [_frame(rng, centres, counts) for _ in range(30)]
    cfg = ClassifyConfig(settled_frames=2, settled_recheck_frames=5)
    clf = _RuleClassifier()
    acc = Accumulator.from_config(AccumulateConfig(), device=device)
    settled = SettledLabels.from_config(cfg, depth=acc.depth)
    flipped_at = 10
    for f, (pts, refl, lab) in enumerate(frames):
        if f == flipped_at:
            clf.flip_x = 1e9  # from now on the network calls everything a drone
        samples = acc.update(detection(pts, refl, lab, device=device), 0.1 * f)
        labels, _ = settled.predict(clf, samples, *acc.predecessors())
        if f >= flipped_at + 5:
            assert (labels == "drone").all(), f
    assert (np.asarray(samples.centroid)[:, 0] >= 50).any()  # some had been birds


def test_time_going_back_restarts_the_streaks(rng):
    centres = np.c_[rng.uniform(20, 80, 10), np.zeros(10), np.full(10, 10.0)]
    frames = [_frame(rng, centres, np.full(10, 6)) for _ in range(8)]
    clf = _RuleClassifier()
    device = "cpu"
    acc = Accumulator.from_config(AccumulateConfig(), device=device)
    settled = SettledLabels.from_config(ClassifyConfig(settled_frames=2, settled_recheck_frames=100), depth=acc.depth)
    reused = []
    for f, t in enumerate([0.0, 0.1, 0.2, 0.3, 0.05, 0.15, 0.25]):  # a new sequence at 0.05
        samples = acc.update(detection(*frames[f], device=device), t)
        settled.predict(clf, samples, *acc.predecessors())
        reused.append(settled.reused)
    assert reused == [0, 0, 10, 10, 0, 0, 10]
    assert clf.seen == [10, 10, 10, 10]  # the network is not called for a frame of settled clusters only
