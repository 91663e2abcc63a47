"""Honest live output: measured vs coasted rows, their position uncertainty, coverage, drone counts,
and the oracle ceiling (truth association of a run's own detections)."""

from __future__ import annotations

import numpy as np

from liswarm.config import TrackConfig
from liswarm.eval.oracle import truth_associated_rows
from liswarm.run_summary import distinct_drones, live_coverage, row_counts
from liswarm.tracking import Detections, Tracker


def test_sigma_is_the_textbook_position_uncertainty_measured_and_coasting(rng):
    """position_sigma == sqrt(max eigenvalue) of a plain 6-state filter's position covariance,
    predicted to the frame time: on measured frames and growing while the track coasts."""
    cfg = TrackConfig(process_noise=1.5, measurement_noise_m=0.2, gate_m=50.0, gate_sigma=100.0, confirm_hits=2,
                      max_missed_frames=10)
    times = np.arange(12) * 0.1
    seen = np.r_[np.ones(7, bool), np.zeros(5, bool)]  # measured 7 frames, then coasts 5
    z0, vel = np.array([10.0, 5.0, 60.0]), np.array([1.0, -2.0, 0.5])
    tracker = Tracker.from_config(cfg)
    q, r, v0 = cfg.process_noise, cfg.measurement_noise_m**2, cfg.birth_speed_mps**2
    H = np.hstack([np.eye(3), np.zeros((3, 3))])
    x, P, t_state = None, None, None
    for t, hit in zip(times, seen):
        z = z0 + vel * t + rng.normal(0, 0.2, 3)
        frame = tracker.step(Detections.from_arrays(z[None] if hit else np.zeros((0, 3)), time_s=t), t)
        if x is None:
            x, P, t_state = np.r_[z, np.zeros(3)], np.diag([r] * 3 + [v0] * 3), t
        elif hit:
            x, P = _predict(x, P, t - t_state, q)
            K = P @ H.T @ np.linalg.inv(H @ P @ H.T + r * np.eye(3))
            x, P, t_state = x + K @ (z - H @ x), (np.eye(6) - K @ H) @ P, t
        _, P_now = _predict(x, P, t - t_state, q)
        assert len(frame) == 1 and bool(frame.measured[0]) == hit
        np.testing.assert_allclose(frame.position_sigma[0], np.sqrt(np.linalg.eigvalsh(P_now[:3, :3]).max()),
                                   rtol=1e-9)
        np.testing.assert_allclose(frame.last_measurement_s[0], t_state)
    sigma_coasting = frame.position_sigma[0]
    assert sigma_coasting > 2 * cfg.measurement_noise_m  # 0.5 s unseen: far less sure than a detection


def _predict(x, P, dt, q):
    F = np.eye(6)
    F[:3, 3:] = dt * np.eye(3)
    Q = q * np.block([[dt**3 / 3 * np.eye(3), dt**2 / 2 * np.eye(3)], [dt**2 / 2 * np.eye(3), dt * np.eye(3)]])
    return F @ x, F @ P @ F.T + Q


def test_row_counts_and_distinct_drones():
    # drone A's track breaks twice (ids 0, 1, 2 one after another), drone B one track (id 5),
    # id 9 a ghost coasting 3 s after its last detection beside them, id 7 a bird
    hyps, labels, live = [], [], []
    for frame in range(30):
        tid = 0 if frame < 10 else (1 if frame < 20 else 2)
        for track, age, label in ((tid, 0.0, "drone"), (5, 0.1 * (frame % 4), "drone"), (9, 3.0, "drone"),
                                  (7, 0.0, "bird")):
            hyps.append([frame, track, 0.0, 0.0, 0.0])
            labels.append(label)
            live.append([1.0 if age == 0 else 0.0, age])
    hyps, labels, live = np.array(hyps), np.array(labels, object), np.array(live)
    assert distinct_drones(hyps, labels, live) == 2
    assert len(np.unique(hyps[:, 1])) == 6  # tracks are counted apart from drones
    counts = row_counts(live)
    assert counts["total"] == 120 and counts["measured"] + counts["coasted"] == 120
    assert counts["coasted"] == int(np.sum(live[:, 1] > 0))


def test_live_coverage_counts_fresh_tracks_within_a_metre():
    truth = _truth(frames=10, drones=2)
    # drone 0 covered in every frame, drone 1 only in frames 0-4 (later rows 1.5 m off: not covered)
    rows = {"frame": [], "id": [], "x": [], "y": [], "z": []}
    for f in range(10):
        for d, off in ((0, 0.2), (1, 0.3 if f < 5 else 1.5)):
            for name, value in zip(("frame", "id", "x", "y", "z"), (f, 10 + d, 10.0 * d + off, 0.0, 50.0)):
                rows[name].append(value)
    cov = live_coverage(truth, {k: np.array(v) for k, v in rows.items()})
    assert cov["drone_frames"] == 20 and cov["covered"] == 15 and cov["coverage"] == 0.75


def _truth(frames, drones, *, birds=0, speed=0.0):
    out = {k: [] for k in ("frame", "time_s", "object_id", "kind", "x", "y", "z", "vx", "vy", "vz", "in_fov", "points")}
    for f in range(frames):
        for o in range(drones + birds):
            for name, value in zip(out, (f, 0.1 * f, o, "drone" if o < drones else "bird", 10.0 * o + speed * 0.1 * f,
                                         0.0, 50.0, speed, 0.0, 0.0, True, 1)):
                out[name].append(value)
    return {k: np.array(v) for k, v in out.items()}


def test_oracle_gives_each_detection_its_object_by_optimal_matching():
    truth = _truth(frames=3, drones=3, birds=1, speed=10.0)  # objects 10 m apart, moving 10 m/s along x
    # per frame: drone 0 seen 0.05 s late (0.5 m further on: matched only by moving the truth),
    # drone 1 twice (0.1 m and 0.4 m off: one detection each object), drone 2 missed, a detection
    # 1.5 m from everything, one at the bird
    det = {k: [] for k in ("frame", "time_s", "x", "y", "z")}
    for f in range(3):
        t0 = 0.1 * f
        for dt, x in ((0.05, 0.0 + 10 * (t0 + 0.05) + 0.1), (0.0, 10.0 + 10 * t0 + 0.1), (0.0, 10.0 + 10 * t0 - 0.4),
                      (0.0, 45.0), (0.0, 30.0 + 10 * t0 + 0.05)):
            for name, value in zip(det, (f, t0 + dt, x, 0.0, 50.0)):
                det[name].append(value)
    det = {k: np.array(v) for k, v in det.items()}
    rows = truth_associated_rows(truth, det)
    assert rows["track_id"].tolist() == [0, 0, 0, 1, 1, 1]  # the bird's detections went to the bird
    assert np.allclose(rows["x"][3:] - 10.0 - 10 * 0.1 * np.arange(3), 0.1)  # the nearer of drone 1's two
    # drone 0's detections lie 0.6 m from its frame-time position but 0.1 m from where it is at
    # the detection's own time: they still match within 0.5 m
    assert len(truth_associated_rows(truth, det, max_distance_m=0.5)["frame"]) == 6


def sim_source(**scenario):
    """A simulated show as a `Source` without its plan (plan-free tracking) and without faults."""
    from liswarm.sim import ScenarioConfig, simulate
    from liswarm.sources import simulation_source, with_plan

    sim = simulate(ScenarioConfig(**{"faults": {}, **scenario}), device="cpu")
    # the simulator's points are in the world frame already (world_frame): its sensor pose is not applied again
    return with_plan(simulation_source(sim, "test show"), no_plan=True)


def test_run_marks_coasted_rows_and_reports_live_exported_and_oracle(tmp_path):
    import json

    from liswarm.config import Config
    from liswarm.outputs import run_pipeline
    from liswarm.tables import read_table

    source = sim_source(drones=12, birds=0, seconds=1.5, seed=2)
    run_pipeline(source, tmp_path / "o", config=Config().with_sensor(source.sensor), device="cpu",
                 show_progress=False, report=False)
    summary = json.loads((tmp_path / "o" / "summary.json").read_text())
    rows = read_table(tmp_path / "o" / "tracks.csv")
    measured = rows["measured"]
    assert set(np.unique(measured)) <= {0.0, 1.0} and measured.sum() > 0
    # a coasted row carries no detection, a measured one does
    assert np.all(rows["points"][measured == 0] == 0) and np.all(rows["points"][measured == 1] > 0)
    assert summary["track_rows"] == {"total": len(measured), "measured": int(measured.sum()),
                                     "coasted": int(len(measured) - measured.sum())}
    assert np.all(rows["sigma_m"] > 0)
    for key in ("metrics", "metrics_live", "metrics_oracle"):
        assert 0 <= summary[key]["precision"] <= 1, key
    assert 0 <= summary["live_coverage"]["coverage"] <= 1
    # the oracle associates by the truth: it cannot switch ids
    assert summary["metrics_oracle"]["id_switches"] == 0
    assert summary["drones"] <= summary["drone_tracks"] <= summary["tracks"]
