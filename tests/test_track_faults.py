"""Fault events: each kind found on a synthetic show that has it, none on one that does not."""

from __future__ import annotations

import numpy as np
import pytest

from liswarm.config import FaultConfig, TrackConfig
from liswarm.constants import G
from liswarm.errors import InputError
from liswarm.tracking import Detections, MotionFaultDetector, PlanFaultDetector, Tracker, make_fault_detector
from synthetic_shows import SyntheticFault, make_show
from track_frames import track_frame

# 40 drones: 2 s hold, then a ~6 s smoothstep transition (drones up to 3 m/s at t = 5 s, the
# accelerations of a real formation change), 10 % missed detections, 0.15 m noise
SHOW = dict(seconds=12.0, hold_s=2.0, miss_rate=0.1, noise_m=0.15, seed=1)
FAST = 38  # one of the fastest drones of the transition


def _events(show, *, plan=True, config=None):
    tracker = Tracker.from_config(TrackConfig(measurement_noise_m=0.15))
    detector = make_fault_detector(config, plan=show.plan if plan else None)
    events = []
    for t, det in zip(show.times, show.detections):
        events += detector.update(tracker.step(det, t))
    return events


def _near(show, fault, events, kinds, radius=4.0):
    """Events of ``kinds`` raised after the fault, near the drone's true position at that time."""
    out = []
    for e in events:
        if e.kind in kinds and e.time_s >= fault.time_s - 0.2:
            truth = show.truth[int(round(e.time_s * 10))]
            dist = np.linalg.norm(truth["position"] - [e.x, e.y, e.z], axis=1)
            if truth["id"][np.argmin(dist)] in (fault.drone, 40) and dist.min() < radius:
                out.append(e)
    return out


@pytest.fixture(scope="module")
def clean_show():
    return make_show(40, **SHOW)


@pytest.mark.parametrize("plan", [True, False])
def test_no_fault_on_a_fault_free_show_with_a_formation_change(clean_show, plan):
    assert _events(clean_show, plan=plan) == []


@pytest.mark.parametrize(
    "fault, kinds, latency",
    [
        (SyntheticFault(5.0, FAST, "fall"), {"fall"}, 0.6),
        (SyntheticFault(4.0, FAST, "freeze"), {"freeze"}, 0.7),
        (SyntheticFault(5.0, 7, "drift", rate=1.5, direction=(0.0, 1.0, 0.0)), {"drift"}, 1.0),
        (SyntheticFault(5.0, 12, "propeller"), {"split"}, 0.6),
        (SyntheticFault(5.0, 20, "vanish"), {"vanish"}, 1.0),
    ],
    ids=["fall", "freeze", "drift", "propeller", "vanish"],
)
def test_each_fault_is_reported_once_and_soon_with_a_plan(fault, kinds, latency):
    show = make_show(40, faults=[fault], **SHOW)
    events = _events(show)
    found = _near(show, fault, events, kinds)
    assert len(found) == 1, events
    assert found[0].time_s - fault.time_s <= latency
    assert found[0].detail
    # nothing else that is not about this drone (or its falling part)
    others = [e for e in events if e not in _near(show, fault, events, {"fall", "drift", "freeze", "vanish", "split"},
                                                   radius=12.0)]
    assert others == []


@pytest.mark.parametrize(
    "fault, kinds",
    [(SyntheticFault(5.0, FAST, "fall"), {"fall"}), (SyntheticFault(5.0, 12, "propeller"), {"split"}),
     (SyntheticFault(5.0, 20, "vanish"), {"vanish"})],
    ids=["fall", "propeller", "vanish"],
)
def test_fall_split_vanish_without_a_plan(fault, kinds):
    show = make_show(40, faults=[fault], **SHOW)
    found = _near(show, fault, _events(show, plan=False), kinds)
    assert len(found) == 1 and found[0].time_s - fault.time_s <= 1.0


def test_drift_without_plan_in_a_holding_formation():
    # a formation holding (and swaying as one) while one drone leaves it at 1.5 m/s
    fault = SyntheticFault(3.0, 10, "drift", rate=1.5, direction=(1.0, 0.0, 0.0))
    kw = {**SHOW, "hold_s": 60.0, "formations": ("wall",)}
    assert _events(make_show(40, **kw), plan=False) == []
    show = make_show(40, faults=[fault], **kw)
    found = _near(show, fault, _events(show, plan=False), {"drift"}, radius=6.0)
    assert len(found) == 1 and found[0].time_s - fault.time_s <= 3.5


def _lone(speeds, rng, dt=0.1):
    """A single drone flying along x with the given speed per frame."""
    x = np.cumsum(np.r_[0.0, np.asarray(speeds[:-1]) * dt])
    tracker, detector, events = Tracker.from_config(TrackConfig(measurement_noise_m=0.05)), MotionFaultDetector(), []
    for k, xk in enumerate(x):
        t = k * dt
        det = Detections.from_arrays([[xk, 100.0, 40.0]] + rng.normal(0, 0.05, (1, 3)), time_s=t)
        events += detector.update(tracker.step(det, t))
    return events


def test_lone_drone_freeze_means_stopped_after_moving(rng):
    events = _lone([3.0] * 40 + [0.0] * 50, rng)
    assert [e.kind for e in events] == ["freeze"]
    # stopped at 4 s; freeze_s = 3 s after its 1-s speed falls below freeze_stop_mps
    assert 4.0 + 3.0 <= events[0].time_s <= 4.0 + 3.0 + 1.2
    assert _lone([0.0] * 90, rng) == []  # hovering from the start is not a freeze


def test_fall_by_speed_is_one_event_per_track(rng):
    # a steady descent faster than fall_speed_mps from the start (no sudden onset), for many frames
    tracker, detector, events = Tracker.from_config(TrackConfig(measurement_noise_m=0.05)), MotionFaultDetector(), []
    for k in range(60):
        t = k * 0.1
        z = 60.0 - t * 6.0
        events += detector.update(tracker.step(Detections.from_arrays([[0, 80.0, z]], time_s=t), t))
    assert [e.kind for e in events] == ["fall"] and "6." in events[0].detail[:20]


def test_birds_raise_no_faults(rng):
    tracker, detector, events = Tracker.from_config(TrackConfig(measurement_noise_m=0.05)), MotionFaultDetector(), []
    for k in range(60):
        t = k * 0.1
        z = 60.0 - max(0.0, t - 2.0) ** 2 * 5.0  # a diving bird
        det = Detections.from_arrays([[0, 80.0, z]], time_s=t, label="bird", score=0.9)
        events += detector.update(tracker.step(det, t))
    assert events == []


def test_table_and_plain_track_lists(clean_show):
    show = make_show(40, faults=[SyntheticFault(5.0, FAST, "fall")], **SHOW)
    tracker, detector = Tracker.from_config(TrackConfig(measurement_noise_m=0.15)), PlanFaultDetector(show.plan)
    for t, det in zip(show.times, show.detections):
        detector.update(track_frame(tracker.update(det, t), t))  # plain Track objects, as a TrackFrame
    table = detector.table()
    assert list(table) == ["time_s", "track_id", "kind", "x", "y", "z", "detail"]
    assert table["kind"].tolist() == ["fall"]


def test_bad_plan_raises_input_error():
    with pytest.raises(InputError, match="plan"):
        make_fault_detector(plan=object())
    with pytest.raises(InputError, match="plan"):
        PlanFaultDetector(object())


# ------------------------------------------------ sparse returns (the show preset), with a plan
# a far show returns a point per drone only every few frames: 70 % missed detections
SPARSE = dict(seconds=12.0, hold_s=2.0, miss_rate=0.7, noise_m=0.07)


def _sparse_events(show):
    from liswarm.config import load_config

    cfg = load_config("show")
    tracker, detector, events = Tracker.from_config(cfg.track), make_fault_detector(cfg.faults, plan=show.plan), []
    for t, det in zip(show.times, show.detections):
        events += detector.update(tracker.step(det, t))
    return events


@pytest.mark.parametrize("seed", [0, 1])
def test_sparse_fault_free_show_raises_nothing(seed):
    assert _sparse_events(make_show(40, seed=seed, **SPARSE)) == []


@pytest.mark.parametrize(
    "fault, kinds, latency",
    [
        (SyntheticFault(5.0, FAST, "fall"), {"fall"}, 1.0),
        (SyntheticFault(4.0, FAST, "freeze"), {"freeze", "drift"}, 1.5),
        (SyntheticFault(5.0, 7, "drift", rate=1.0, direction=(0.0, 1.0, 0.0)), {"drift"}, 3.0),
        (SyntheticFault(5.0, 12, "propeller"), {"split", "fall", "drift"}, 2.0),
    ],
    ids=["fall", "freeze", "drift", "propeller"],
)
@pytest.mark.parametrize("seed", [0, 1])
def test_sparse_fault_is_reported_once_from_detections(fault, kinds, latency, seed):
    show = make_show(40, faults=[fault], seed=seed, **SPARSE)
    events = _sparse_events(show)
    assert len(events) == 1, events
    assert events[0].kind in kinds and 0.0 <= events[0].time_s - fault.time_s <= latency
    assert f"plan drone {fault.drone}" in events[0].detail


class _Row:
    """A static plan: a row of 3 slots, 1.85 m apart, 180 m from the sensor."""

    slots = np.array([[180.0, 0.0, 40.0], [180.0, 1.85, 40.0], [180.0, 3.7, 40.0]])

    def positions(self, t):
        return self.slots.copy()


def _frames(rows):
    """A plain Track list from (track id, position, hit) rows."""
    from liswarm.tracking import Track

    return [Track(int(i), "confirmed", np.asarray(p, float), np.zeros(3), "drone", 1.0, 1, 20, 0 if hit else 1, 20,
                  np.asarray(p, float) if hit else np.full(3, np.nan)) for i, p, hit in rows]


def _row_events(extra):
    """Three drones seen on their slots for 2 s, then the middle one no longer on its slot and
    ``extra(k)`` rows added at frames k >= 20."""
    cfg = FaultConfig(noise_m=0.07, drift_reclaim_m=0.8)
    detector, events = PlanFaultDetector.from_config(cfg, plan=_Row()), []
    slots = _Row.slots
    for k in range(40):
        rows = [(0, slots[0], True), (1, slots[1], k < 20), (2, slots[2], True)] + (extra(k) if k >= 20 else [])
        events += detector.update(track_frame(_frames(rows), 0.1 * k))
    return events


def test_a_tied_tracks_run_holds_only_the_detections_since_it_was_last_on_its_slot():
    # the middle drone leaves its slot for 3 frames, comes back, and leaves again: its fits must
    # weigh only the new run, not what is left of the old one in its buffer
    detector, slots = PlanFaultDetector(_Row(), noise_m=0.07), _Row.slots
    for k in range(27):
        away = k in (20, 21, 22, 26)
        rows = [(0, slots[0], True), (1, slots[1] + [0.0, 0.0, 1.0 if away else 0.0], True), (2, slots[2], True)]
        assert detector.update(track_frame(_frames(rows), 0.1 * k)) == []
    T, Q = detector._run(detector.history.row_of(1), 2.6)
    np.testing.assert_allclose(T, [2.6])
    np.testing.assert_allclose(Q, [slots[1] + [0.0, 0.0, 1.0]])


def test_a_fall_seen_only_in_new_tracks_is_reported_for_its_drone():
    # the middle drone falls from t = 1.95 s; each of its detections (every third frame) starts
    # a new track (100 + k), as a drone falling at g outruns its own
    def falling(k):
        dt = 0.1 * k - 1.95
        return [(100 + k, _Row.slots[1] - [0.0, 0.0, 0.5 * G * dt * dt], True)] if k % 3 == 0 else []

    events = _row_events(falling)
    assert [e.kind for e in events] == ["fall"] and "plan drone 1" in events[0].detail
    assert events[0].time_s <= 2.8


def test_something_hovering_below_the_show_is_no_fall_and_no_part():
    # a bird (or a pole top) 3 m under the row, seen every third frame, hardly moving
    events = _row_events(lambda k: [(100 + k, _Row.slots[1] + [0.0, 0.1 * (k % 2), -3.0], True)] if k % 3 == 0 else [])
    assert events == []


def test_vanish_frames_zero_turns_vanish_off():
    fault = SyntheticFault(5.0, 20, "vanish")
    show = make_show(40, faults=[fault], **SHOW)
    assert any(e.kind == "vanish" for e in _events(show))
    assert _events(show, config=FaultConfig(vanish_frames=0)) == []


def test_match_faults_reports_late_faults_where_the_drone_is_then():
    from liswarm.eval.faults import match_faults

    injected = [{"time_s": 10.0, "kind": "drift", "x": 0.0, "y": 0.0, "z": 50.0},
                {"time_s": 20.0, "kind": "propeller", "x": 0.0, "y": 30.0, "z": 50.0}]
    # the drift reported 2 s late, 8 m on (its formation moved), the propeller as its drone sinks
    detected = [{"time_s": 12.0, "kind": "drift", "x": 8.0, "y": 0.0, "z": 50.0, "track_id": 1},
                {"time_s": 21.0, "kind": "drift", "x": 0.0, "y": 30.0, "z": 49.5, "track_id": 2}]

    def locate(i, t):  # the drift drone moves at 4 m/s with its formation
        return np.array([[4.0 * (t - 10.0), 0.0, 50.0]]) if i == 0 else np.array([[0.0, 30.0, 50.0]])

    strict = match_faults(injected, detected)
    assert strict["matched"] == 0 and strict["false_alarms"] == 2
    late = match_faults(injected, detected, late_s=10.0, locate=locate)
    assert late["late"] == 2 and late["false_alarms"] == 0
    assert late["reported_s"] == pytest.approx([2.0, 1.0])
    assert match_faults(injected, detected, late_s=10.0)["late"] == 1  # without locate: 8 m from the start


def test_reference_lookup_equals_a_search_of_every_row(clean_show):
    """The one-column lookup of the state `window` seconds ago equals searching each track's own
    history, with tracks born and deleted along the way (10 % missed detections)."""
    tracker, detector = Tracker.from_config(TrackConfig(measurement_noise_m=0.15)), MotionFaultDetector()
    history = detector.history
    checked = young = 0
    for frame, (t, det) in enumerate(zip(clean_show.times, clean_show.detections)):
        if 30 <= frame < 50:  # half the swarm unseen for 2 s: its tracks die and are born again
            keep = det.position[:, 0] > np.median(det.position[:, 0])
            det = Detections.from_arrays(det.position[keep], time_s=det.time_s[keep])
        tracks = tracker.step(det, t)
        detector.update(tracks)
        rows = np.array([history.row_of(i) for i in tracks.track_id], np.int64)
        for window in (1.0, 3.0):
            ht = history.ring.t[rows]
            gap = np.abs(np.where(np.isnan(ht), np.inf, ht) - (t - window))
            col = np.argmin(gap, axis=1)
            n = np.arange(len(rows))
            ok = (gap[n, col] <= 0.25 * window) & (ht[n, col] - history.rows.born_t[rows] >= 1.0)
            p, v, when = history.reference(rows, t, window, settle_s=1.0)
            np.testing.assert_array_equal(p, np.where(ok[:, None], history.ring.position[rows, col], np.nan))
            np.testing.assert_array_equal(v, np.where(ok[:, None], history.ring.velocity[rows, col], np.nan))
            np.testing.assert_array_equal(when, np.where(ok, ht[n, col], np.nan))
            checked += int(ok.sum())
            young += int((~ok).sum())
    assert checked > 1000 and young > 50  # both paths ran


def test_a_frame_listing_a_track_twice_is_an_input_error():
    arrays = Tracker().step(Detections.from_arrays(np.array([[0.0, 100.0, 20.0]]), time_s=0.0), 0.0)
    twice = arrays.select(np.r_[0, 0])
    with pytest.raises(InputError, match="track_id twice"):
        MotionFaultDetector().update(twice)


def test_truth_locator_follows_a_faulty_drone_of_a_moving_formation():
    # a drift injected at x = 185 m in a formation flying at 4 m/s toward the sensor is reported 1.5 s
    # later 6 m away: by the start position alone that is a false alarm, following the drone a late find
    from liswarm.eval.faults import match_faults, truth_locator

    times = np.round(np.arange(0.0, 6.0, 0.1), 1)
    truth = {"frame": np.arange(len(times)), "time_s": times, "object_id": np.full(len(times), 7),
             "x": 185.0 - 4.0 * np.clip(times - 3.0, 0, None), "y": np.zeros(len(times)),
             "z": np.full(len(times), 50.0)}
    injected = [{"time_s": 3.0, "object_id": 7, "kind": "drift", "x": 185.0, "y": 0.0, "z": 50.0, "detail": ""}]
    reported = [{"time_s": 4.5, "track_id": 7, "kind": "drift", "x": 179.0, "y": 0.0, "z": 50.0}]
    plain = match_faults(injected, reported, window_s=1.0, late_s=10.0)
    assert plain["late"] == 0 and plain["false_alarms"] == 1
    followed = match_faults(injected, reported, window_s=1.0, late_s=10.0, locate=truth_locator(truth, injected))
    assert followed["late"] == 1 and followed["false_alarms"] == 0
    assert followed["reported_s"][0] == pytest.approx(1.5)
