"""TrackFrame, TrackHistory and the constructors of the tracker and the fault detectors."""

from __future__ import annotations

import numpy as np
import pytest

from liswarm.config import FaultConfig, TrackConfig
from liswarm.errors import InputError
from liswarm.tracking import (
    STATE_NAMES, Detections, MotionFaultDetector, PlanFaultDetector, Track, TrackFrame, Tracker, make_fault_detector,
)
from liswarm.tracking.history import TrackHistory
from track_frames import track_frame


def _one_track(t: float, x: float) -> TrackFrame:
    tr = Track(7, "confirmed", np.array([x, 100.0, 30.0]), np.array([1.0, 0.0, 0.0]), "drone", 1.0, 3, 50, 0, 50)
    return track_frame([tr], t)


@pytest.mark.parametrize("rate_hz, window_s", [(20.0, 8.0), (10.0, 3.0), (40.0, 2.0)])
def test_ring_covers_the_configured_drift_window_at_the_frame_rate(rate_hz, window_s):
    detector = MotionFaultDetector(drift_window_s=window_s)
    dt = 1.0 / rate_hz
    frames = int(round((window_s * 1.5 + 1.0) * rate_hz))
    for k in range(frames):
        detector.update(_one_track(k * dt, 1.0 * k * dt))
    history, t = detector.history, (frames - 1) * dt
    assert history.ring_frames >= 1.25 * window_s * rate_hz
    p, v, when = history.reference(np.array([history.row_of(7)]), t, window_s, settle_s=1.0)
    # the track moves at 1 m/s along x: its position window_s ago, exactly
    np.testing.assert_allclose(when, [t - window_s], atol=1e-9)
    np.testing.assert_allclose(p[0], [t - window_s, 100.0, 30.0], atol=1e-9)


def test_ring_growth_keeps_every_kept_frame_in_order():
    history = TrackHistory(window_s=1.0)
    times = list(np.arange(5) * 0.1) + list(0.4 + np.arange(1, 60) * 0.02)  # the frame step shrinks at 0.42 s
    for t in times:
        frame = _one_track(t, 3.0 * t)
        rows, _ = history.assign(frame)
        history.record(frame, rows)
        history.end_frame(frame, rows, history.gone(frame))
    assert 52 <= history.ring_frames <= 53  # ceil(1 s / 0.02 s) + 2, whichever way the step rounds
    row = np.array([history.row_of(7)])
    t = times[-1]
    kept = [tk for tk in times if tk >= t - 1.0]
    for tk in kept:  # brute force: every kept frame is found at its own time, with its own state
        p, _, when = history.reference(row, t, t - tk, settle_s=-np.inf)
        np.testing.assert_allclose(when, [tk], atol=1e-12)
        np.testing.assert_allclose(p[0, 0], 3.0 * tk, atol=1e-12)


def test_settings_are_keywords_with_from_config_and_unknown_names_fail():
    assert MotionFaultDetector(drift_m=2.0).config == FaultConfig(drift_m=2.0)
    assert MotionFaultDetector.from_config(FaultConfig(drift_m=2.0)).config == FaultConfig(drift_m=2.0)
    assert Tracker(measurement_noise_m=0.05).config == Tracker.from_config(TrackConfig(measurement_noise_m=0.05)).config
    with pytest.raises(InputError, match="faults.drift_metres"):
        MotionFaultDetector(drift_metres=2.0)
    with pytest.raises(InputError, match="track.gate"):
        Tracker(gate=2.0)


def test_make_fault_detector_picks_the_detector_by_plan():
    class Plan:
        def positions(self, t):
            return np.zeros((3, 3))

    assert type(make_fault_detector(FaultConfig())) is MotionFaultDetector
    detector = make_fault_detector(FaultConfig(noise_m=0.07), plan=Plan())
    assert type(detector) is PlanFaultDetector and detector.config.noise_m == 0.07


@pytest.mark.parametrize("bad", [[], {}, None])
def test_fault_update_takes_only_a_track_frame(bad):
    with pytest.raises(InputError, match="TrackFrame"):
        MotionFaultDetector().update(bad)


def test_track_frame_codes_name_the_states_and_labels_of_the_tracks():
    tracker = Tracker(confirm_hits=2, max_missed_frames=3)
    labels = ["drone", "bird"]
    for k in range(6):
        seen = [0, 1] if k < 4 else [1]  # track 0 coasts from frame 4
        det = Detections.from_arrays(np.array([[k * 0.1, 0.0, 30.0], [k * 0.1, 10.0, 30.0]])[seen], time_s=k * 0.1,
                                     label=[labels[i] for i in seen], score=0.9)
        frame = tracker.step(det, k * 0.1)
    tracks = tracker.tracks
    assert [tr.state for tr in tracks] == frame.state_names.tolist() == ["lost", "confirmed"]
    assert [tr.label for tr in tracks] == frame.label_names.tolist() == ["drone", "bird"]
    assert [STATE_NAMES[c] for c in frame.state] == ["lost", "confirmed"]
    assert frame.time_s == 0.5 and frame.frame == 5 and len(frame.reported()) == 2
    table = tracker.table(states=("confirmed",), backfill=False)
    assert table["label"].dtype == np.dtype("<U7") and set(table["label"]) == {"drone", "bird"}
