"""Clutter is never a drone: static tracks on background structure are labelled clutter; drones
that hold still (by a wall, a formation in a hold, frozen by a fault) stay drones."""

from __future__ import annotations

import numpy as np
import pytest

from liswarm.tracking import Detections, Tracker
from liswarm.tracking.clutter import background_gap
from liswarm.tracking.track_frame import CLUTTER, DRONE, LABEL_NAMES


def test_background_gap_equals_brute_force(rng):
    points = rng.uniform(-5, 5, (3000, 3))
    centroid = rng.uniform(-4, 4, (40, 3))
    extent = rng.uniform(0.05, 1.0, (40, 3))
    got = background_gap(points, centroid, extent, reach_m=0.6)
    half = extent / 2
    for j in range(len(centroid)):
        excess = np.maximum(np.abs(points - centroid[j]) - half[j], 0.0)
        d = np.linalg.norm(excess, axis=1)
        d = d[~np.all(excess <= 0.15, axis=1)]  # its own returns (box grown by a voxel) do not count
        want = d.min() if len(d) and d.min() <= 0.6 else np.inf
        assert got[j] == pytest.approx(want, abs=1e-12) if np.isfinite(want) else np.isinf(got[j])


def _wall(x=0.0, spacing=0.1):
    """Returns of a wall in the plane x = ``x``, 6 m wide, 2-12 m high."""
    y, z = np.meshgrid(np.arange(-3, 3, spacing), np.arange(2, 12, spacing))
    return np.c_[np.full(y.size, x), y.ravel(), z.ravel()]


def _drone_points(centre, rng, span=0.4, count=12):
    return centre + rng.uniform(-span / 2, span / 2, (count, 3))


def _run(frames, rng, seconds=20.0, dt=0.1):
    """frames(t) -> (detection centres [D, 3], background points [P, 3]); the tracker sees each
    detection with its box from its own points and its gap to the background."""
    tracker = Tracker(confirm_hits=2)
    label = {}
    for k in range(int(seconds / dt)):
        t = k * dt
        centres, background = frames(t)
        own = [_drone_points(c, rng) for c in centres]
        points = np.concatenate(own + [background]) if len(centres) else background
        size = np.array([p.max(0) - p.min(0) for p in own]).reshape(-1, 3)
        pos = np.array([p.mean(0) for p in own]).reshape(-1, 3)
        gap = background_gap(points, pos, size, reach_m=tracker.config.clutter_contact_m)
        out = tracker.step(Detections(position=pos, time_s=np.full(len(pos), t), size=size,
                                      points=np.full(len(pos), 12), label=np.full(len(pos), "drone"),
                                      score=np.ones(len(pos)), cluster=np.arange(len(pos)), background_gap_m=gap), t)
        for tid, code in zip(out.track_id.tolist(), out.label.tolist()):
            label.setdefault(tid, set()).add(LABEL_NAMES[code])
    return label


def test_pole_top_on_a_wall_is_clutter(rng):
    # a fragment on top of the wall's edge, seen every frame for 20 s
    wall = _wall()
    labels = _run(lambda t: (np.array([[0.3, 0.0, 12.3]]), wall), rng)
    assert len(labels) == 1 and "clutter" in next(iter(labels.values()))


def test_drone_hovering_a_metre_from_a_wall_stays_a_drone(rng):
    labels = _run(lambda t: (np.array([[1.0, 0.0, 6.0]]), _wall()), rng)
    assert labels == {0: {"drone"}}


def test_formation_holding_still_for_20_s_stays_drones(rng):
    grid = np.array([[100.0, y, z] for y in np.arange(0, 9.25, 1.85) for z in np.arange(30, 39.25, 1.85)])
    ground = np.c_[rng.uniform(0, 200, (3000, 2)), np.zeros(3000)]
    labels = _run(lambda t: (grid, ground), rng)
    assert len(labels) == len(grid) and all(v == {"drone"} for v in labels.values())


def test_drone_frozen_by_a_fault_stays_a_drone(rng):
    # flies 5 s at 2 m/s beside a tree line, then freezes in the air for 15 s
    trees = np.c_[rng.uniform(90, 110, (2000, 1)), rng.uniform(10, 14, (2000, 1)), rng.uniform(0, 12, (2000, 1))]

    def frame(t):
        return np.array([[95.0 + 2.0 * min(t, 5.0), 0.0, 20.0]]), trees

    labels = _run(frame, rng)
    assert labels == {0: {"drone"}}


def test_label_codes():
    assert LABEL_NAMES == ("drone", "bird", "unknown", "clutter") and LABEL_NAMES[CLUTTER] == "clutter"
    assert DRONE == 0


def test_simulated_clutter_never_reaches_the_drone_outputs(tmp_path):
    """The simulator's trees, poles and roofs (liswarm/sim/clutter.py) in a short show: tracks
    judged clutter are far from every drone, and none of them is in trajectories.csv."""
    import json

    from liswarm.config import Config
    from liswarm.outputs import run_pipeline
    from liswarm.tables import read_table
    from test_track_live import sim_source

    source = sim_source(drones=6, birds=0, seconds=3.0, seed=0)
    run_pipeline(source, tmp_path / "o", config=Config().with_sensor(source.sensor), device="cpu",
                 show_progress=False, report=False)
    summary = json.loads((tmp_path / "o" / "summary.json").read_text())
    tracks = read_table(tmp_path / "o" / "tracks.csv")
    clutter_ids = np.unique(tracks["track_id"][tracks["label"] == "clutter"])
    assert summary["clutter_tracks"] == len(clutter_ids) >= 2
    traj = read_table(tmp_path / "o" / "trajectories.csv")
    assert not np.isin(traj["track_id"], clutter_ids).any()
    truth = source.truth
    drone = np.asarray(truth["kind"]).astype(str) == "drone"
    drones = np.c_[truth["x"], truth["y"], truth["z"]].astype(float)[drone]
    rows = np.isin(tracks["track_id"], clutter_ids)
    where = np.c_[tracks["x"], tracks["y"], tracks["z"]][rows]
    assert np.min(np.linalg.norm(where[:, None] - drones[None], axis=2)) > 5.0
