"""Plan-aided tracking (liswarm/tracking/plan_tracker.py) against the truth of synthetic shows.

Each detection is made from one known drone (or bird), so the truth of every (detection, track)
pair is known: a test checks which track each detection ended in.
"""

import numpy as np
import pytest

from liswarm.config import TrackConfig
from liswarm.constants import G
from liswarm.errors import InputError
from liswarm.tracking import Detections, Tracker
from liswarm.tracking.plan_tracker import FREE_ID_BASE, PlanTracker

PERIOD = 0.1  # [s]
NOISE = 0.05  # [m]
SPACING = 1.85  # [m]


class _LinearPlan:
    """A grid at 150 m that flies, from t0 to t1, to a shuffled ring (paths cross), then holds."""

    def __init__(self, count: int, *, t0: float = 1.0, t1: float = 5.0, seed: int = 0):
        side = int(np.ceil(np.sqrt(count)))
        ix, iz = np.divmod(np.arange(count), side)
        self.start = np.column_stack([np.full(count, 150.0), ix * SPACING, 20.0 + iz * SPACING])
        angle = np.random.default_rng(seed).permutation(count) * 2 * np.pi / count
        radius = count * SPACING / (2 * np.pi)
        self.end = np.column_stack([np.full(count, 150.0), radius * np.cos(angle), 30.0 + radius * np.sin(angle)])
        self.t0, self.t1 = t0, t1

    def _u(self, t):
        return np.clip((np.asarray(t, float) - self.t0) / (self.t1 - self.t0), 0.0, 1.0)

    def positions(self, t):
        return self.start + self._u(t) * (self.end - self.start)

    def velocities(self, t):
        moving = float(self.t0 < float(t) < self.t1)
        return moving * (self.end - self.start) / (self.t1 - self.t0)


def _run(plan, frames, *, seen=0.3, faulty=None, bird=None, seed=1, **settings):
    """Runs a `PlanTracker` over ``frames``; returns it and, per detection, (frame, truth, track id).

    ``faulty(drone_positions, t)`` moves drones off their plan; ``bird(t)`` gives a bird's position
    (label "bird") or None.
    """
    rng = np.random.default_rng(seed)
    tracker = PlanTracker(plan, TrackConfig(measurement_noise_m=0.1, **settings))
    out = []
    for k in range(frames):
        t = k * PERIOD
        offset = rng.uniform(0, PERIOD, len(plan.start))
        truth = plan.positions(t) + plan.velocities(t) * offset[:, None]
        if faulty is not None:
            truth = faulty(truth, t + offset)
        shown = np.flatnonzero(rng.random(len(truth)) < seen)
        q = truth[shown] + rng.normal(0, NOISE, (len(shown), 3))
        times, labels, who = t + offset[shown], ["unknown"] * len(shown), list(shown)
        b = bird(t) if bird is not None else None
        if b is not None:
            q, times = np.vstack([q, b]), np.r_[times, t]
            labels, who = labels + ["bird"], who + [-1]
        frame = tracker.step(Detections.from_arrays(q, time_s=times, label=np.array(labels)), t, frame=k)
        hit = np.flatnonzero(frame.misses == 0)
        for row in hit:  # which detection each hit track took (its raw measurement)
            j = int(np.argmin(np.linalg.norm(q - frame.measurement[row], axis=1)))
            out.append((k, who[j], int(frame.track_id[row])))
    return tracker, np.array(out, np.int64).reshape(-1, 3)


def test_formation_change_with_sparse_detections_keeps_every_id():
    plan = _LinearPlan(49)
    tracker, pairs = _run(plan, 70, seen=0.25)
    drones = pairs[pairs[:, 1] >= 0]
    assert len(drones) > 600
    # every detection of drone i went to track i (its plan row), through the crossing paths
    np.testing.assert_array_equal(drones[:, 2], drones[:, 1])
    np.testing.assert_array_equal(tracker.tied_slots(drones[:, 2]), drones[:, 1])
    assert len(np.unique(drones[:, 2])) == 49


def test_drifting_and_falling_drones_keep_their_ids_off_plan():
    plan = _LinearPlan(36, t0=100.0, t1=101.0)  # holding a grid

    def faulty(truth, t):
        truth = truth.copy()
        truth[5, 2] += np.maximum(t[5] - 2.0, 0.0) * 1.0  # drifts up at 1 m/s from 2 s
        fall = np.maximum(t[17] - 2.0, 0.0)
        truth[17, 2] -= 0.5 * G * fall**2  # falls from 2 s
        return truth

    _, pairs = _run(plan, 33, seen=0.6, faulty=faulty)
    drift = pairs[(pairs[:, 1] == 5) & (pairs[:, 0] >= 28)]  # ≥ 0.8 m off its slot
    assert len(drift) >= 2 and (drift[:, 2] == 5).all()
    fall = pairs[(pairs[:, 1] == 17) & (pairs[:, 0] >= 26)]  # ≥ 0.9 m below its slot
    assert len(fall) >= 2 and (fall[:, 2] == 17).all()
    healthy = pairs[(pairs[:, 1] >= 0) & ~np.isin(pairs[:, 1], [5, 17])]
    np.testing.assert_array_equal(healthy[:, 2], healthy[:, 1])


def test_bird_crossing_the_formation_gets_a_plan_free_id_and_no_plan_name():
    plan = _LinearPlan(36, t0=100.0, t1=101.0)
    centre = plan.start.mean(axis=0)

    def bird(t):  # through the grid at 8 m/s, frames 10-40
        return None if not 1.0 <= t <= 4.0 else centre + np.array([0.0, -12.0 + 8.0 * (t - 1.0), 0.3])

    tracker, pairs = _run(plan, 45, seen=0.5, bird=bird)
    birds = pairs[pairs[:, 1] == -1]
    assert len(birds) >= 25
    assert (birds[:, 2] >= FREE_ID_BASE).all()
    assert (tracker.tied_slots(birds[:, 2]) == -1).all()
    drones = pairs[pairs[:, 1] >= 0]
    np.testing.assert_array_equal(drones[:, 2], drones[:, 1])


def test_table_keeps_slot_coasting_between_detections_and_ends_at_the_last():
    plan = _LinearPlan(9)
    tracker, pairs = _run(plan, 60, seen=0.2)
    table = tracker.table(fill_gaps=True)
    for drone in range(9):
        mine = table["track_id"] == drone
        seen = pairs[pairs[:, 2] == drone, 0]
        frames = table["frame"][mine]
        np.testing.assert_array_equal(frames, np.arange(seen.min(), seen.max() + 1))
        # coasted rows on the slot: the plan (plus offset) there, not a straight line
        t = table["time_s"][mine]
        xyz = np.column_stack([table[a][mine] for a in "xyz"])
        planned = np.array([plan.positions(ti)[drone] for ti in t])
        assert np.abs(xyz - planned).max() < 0.5


def test_bad_settings_and_plans_are_one_line_errors():
    with pytest.raises(InputError, match="track.plan_gate_sigma"):
        TrackConfig(plan_gate_sigma=0.0)
    with pytest.raises(InputError, match="track.plan_max_missed_frames"):
        TrackConfig(plan_max_missed_frames=-1)
    with pytest.raises(InputError, match="plan must have positions"):
        PlanTracker(object())
    with pytest.raises(InputError, match="expected Detections"):
        PlanTracker(_LinearPlan(4)).step([], 0.0)
    assert Tracker(plan_aided=False).config.plan_aided is False


def test_live_rows_carry_their_last_detection_time_and_uncertainty():
    # the summary's live coverage and drone estimate read these: NaN would count no drone as seen
    plan = _LinearPlan(16)
    tracker, _ = _run(plan, 30, seen=0.3)
    frame = tracker.step(Detections.empty(), 30 * PERIOD)
    planned = frame.track_id < FREE_ID_BASE
    assert planned.any()
    last = frame.last_measurement_s[planned]
    assert np.all(np.isfinite(last)) and np.all(last <= 30 * PERIOD)
    sigma = frame.position_sigma[planned]
    assert np.all(sigma >= 0.1) and np.all(np.isfinite(sigma))  # at least the measurement noise
