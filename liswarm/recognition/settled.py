"""`SettledLabels`: the network runs only on clusters whose class is not settled yet.

A drone of a show is seen frame after frame, and once its accumulated points have given the
same confident label several frames running, classifying it again every frame only repeats the
answer: on the CPU that was 24 of 58 ms of a 500-drone frame and 420 of 640 ms at 5,000 drones.
A cluster whose accumulator predecessor (`Accumulator.predecessors`) carries a label with a streak
of ``settled_frames`` confident frames (score >= ``settled_score``) keeps it and its score; once
every ``settled_recheck_frames`` frames of a streak it is classified again, so a label that would
change does within that many frames. The rechecks of different chains fall on different frames
(each chain takes a phase when its streak starts): a show whose drones all settled together
rechecks a tenth of them each frame, not all of them every tenth frame (a latency spike).
``settled_frames = 0`` classifies every cluster every frame.
"""

from __future__ import annotations

from collections import deque

import numpy as np

from liswarm.recognition.classifier import UNKNOWN

__all__ = ["SettledLabels"]


class SettledLabels:
    """Labels of the last frames' clusters and their streaks, aligned with an accumulator's history.

    Args:
        depth: frames an accumulator predecessor may lie back (`Accumulator.depth`).
        settled_frames: confident frames running after which a label is kept (0: never kept).
        settled_score: a label's probability at least this is confident.
        recheck_frames: a kept label is classified again every this many frames.
        unknown_below_points: clusters with fewer accumulated points are "unknown" (never kept).
    """

    def __init__(self, depth: int, *, settled_frames: int = 5, settled_score: float = 0.9,
                 recheck_frames: int = 10, unknown_below_points: int = 3):
        self.settled_frames, self.settled_score = int(settled_frames), float(settled_score)
        self.recheck_frames, self.unknown_below_points = max(int(recheck_frames), 1), int(unknown_below_points)
        self._frames = deque(maxlen=max(int(depth), 1))  # per past frame: (labels, scores, streak, phase)
        self.reused = 0  # clusters of the last frame that kept a settled label …
        self.clusters = 0  # … of this many

    @classmethod
    def from_config(cls, config, *, depth: int) -> SettledLabels:
        """From a `liswarm.config.ClassifyConfig` (``settled_frames``, ``settled_score``,
        ``settled_recheck_frames``, ``unknown_below_points``)."""
        return cls(depth, settled_frames=config.settled_frames, settled_score=config.settled_score,
                   recheck_frames=config.settled_recheck_frames, unknown_below_points=config.unknown_below_points)

    def reset(self):
        self._frames.clear()

    def predict(self, classifier, samples, parent: np.ndarray, parent_age: np.ndarray):
        """(labels, scores) of every cluster of ``samples``, as ``classifier.predict`` gives them,
        the network run only on the clusters without a settled predecessor.

        Args:
            parent, parent_age: each cluster's predecessor (index in its frame, frames back;
                -1 / 0 for none), from the accumulator update that made ``samples``.
        """
        n = len(samples)
        prev_label = np.full(n, UNKNOWN, dtype="<U7")
        prev_score = np.zeros(n, np.float32)
        prev_streak = np.zeros(n, np.int64)
        prev_phase = np.zeros(n, np.int64)
        parent, parent_age = np.asarray(parent, np.int64), np.asarray(parent_age, np.int64)
        for age in np.unique(parent_age[(parent >= 0) & (parent_age >= 1) & (parent_age <= len(self._frames))]):
            rows = np.flatnonzero((parent >= 0) & (parent_age == age))
            labels, scores, streak, phase = self._frames[-int(age)]
            src = parent[rows]
            prev_label[rows], prev_score[rows] = labels[src], scores[src]
            prev_streak[rows], prev_phase[rows] = streak[src], phase[src]
        recheck = self.recheck_frames
        reuse = np.zeros(n, bool)
        if self.settled_frames > 0:
            reuse = (prev_streak >= self.settled_frames) & ((prev_streak + 1 + prev_phase) % recheck != 0)
            reuse &= np.asarray(samples.point_total) >= self.unknown_below_points  # too few points: "unknown" as ever
        labels, scores = prev_label.copy(), prev_score.copy()
        run = np.flatnonzero(~reuse)
        if len(run) == n:
            labels, scores = classifier.predict(samples)
        elif len(run):
            labels[run], scores[run] = classifier.predict(samples.subset(run))
        # a streak counts the confident frames in a row with the same label along the chain
        confident = (labels != UNKNOWN) & (scores >= self.settled_score)
        streak = np.where(confident, np.where(labels == prev_label, prev_streak + 1, 1), 0)
        # a new streak takes its phase from its place in the frame: chains that start together
        # spread their rechecks over the period
        phase = np.where(streak > 1, prev_phase, np.arange(n) % recheck)
        self._frames.append((labels, scores, streak, phase))
        self.reused, self.clusters = int(reuse.sum()), n
        return labels, scores
