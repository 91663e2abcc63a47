"""Plan evaluation against scipy's Bernstein polynomials (BPoly), clamping and bad input."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.interpolate import BPoly

from liswarm.errors import InputError
from liswarm.plans import Plan, elevate_to_cubic


def _random_plan(rng, drones=40, shared=False):
    times, ctrl = [], []
    for _ in range(drones):
        k = 12 if shared else int(rng.integers(1, 30))
        t = np.linspace(0.0, 50.0, k) if shared else np.cumsum(rng.uniform(0.05, 4.0, k)) - 3.0
        c = rng.normal(0, 20, (max(k - 1, 1), 4, 3))
        c[1:, 0] = c[:-1, 3]  # continuous at keypoints (not required, as in real files)
        times.append(t)
        ctrl.append(c[: max(k - 1, 1)] if k > 1 else c[:1, :1].repeat(4, 1))
    return Plan([f"d{i}" for i in range(drones)], times, ctrl), times, ctrl


def _reference(times, ctrl, drone, t):
    tk, c = times[drone], ctrl[drone]
    if tk.size == 1:
        return c[0, 0]
    bp = BPoly(np.moveaxis(c, 0, 1), tk)  # Bernstein coefficients [4, segments, 3]
    return bp(np.clip(t, tk[0], tk[-1]))


@pytest.mark.parametrize("shared", [False, True])
def test_positions_equal_bpoly(rng, shared):
    plan, times, ctrl = _random_plan(rng, shared=shared)
    assert plan._shared == shared
    for t in np.concatenate([rng.uniform(-5, 120, 60), np.concatenate(times[:5])]):  # also exactly at knots
        got = plan.positions(t)
        assert got.shape == (plan.drone_count, 3)
        want = np.stack([_reference(times, ctrl, d, t) for d in range(plan.drone_count)])
        np.testing.assert_allclose(got, want, atol=1e-9, rtol=0)


def test_array_of_times_and_clamping(rng):
    plan, times, _ = _random_plan(rng)
    ts = rng.uniform(-10, 130, 25)
    many = plan.positions(ts)
    assert many.shape == (25, plan.drone_count, 3)
    np.testing.assert_allclose(many, np.stack([plan.positions(t) for t in ts]), atol=1e-12)
    np.testing.assert_allclose(plan.positions(plan.start_s - 100), plan.first_points, atol=1e-12)
    np.testing.assert_allclose(plan.positions(plan.end_s + 100), plan.last_points, atol=1e-12)
    assert plan.start_s == min(t[0] for t in times) and plan.end_s == max(t[-1] for t in times)


def test_velocities_match_bpoly_derivative(rng):
    plan, times, ctrl = _random_plan(rng, drones=10)
    for t in rng.uniform(plan.start_s, plan.end_s, 20):
        v = plan.velocities(t)
        for d in range(10):
            tk = times[d]
            if tk.size == 1 or not tk[0] <= t <= tk[-1]:
                np.testing.assert_allclose(v[d], 0.0)
                continue
            want = BPoly(np.moveaxis(ctrl[d], 0, 1), tk).derivative()(t)
            np.testing.assert_allclose(v[d], want, atol=1e-8)


def test_dense_keypoints_in_one_bin_fall_back_to_search(rng):
    # one drone with 2,000 keypoints in 1 s among sparse ones: more than the grid's few steps per bin
    t_dense = np.linspace(10.0, 11.0, 2000)
    c_dense = rng.normal(size=(1999, 4, 3))
    t_sparse = np.array([0.0, 100.0])
    c_sparse = rng.normal(size=(1, 4, 3))
    plan = Plan(["dense", "sparse"], [t_dense, t_sparse], [c_dense, c_sparse])
    for t in rng.uniform(9.9, 11.1, 50):
        got = plan.positions(t)
        np.testing.assert_allclose(got[0], _reference([t_dense], [c_dense], 0, t), atol=1e-9)
        np.testing.assert_allclose(got[1], _reference([t_sparse], [c_sparse], 0, t), atol=1e-9)


def test_degree_elevation_is_exact(rng):
    p0, p1, q, c1, c2 = (rng.normal(size=(1, 3)) for _ in range(5))
    u = np.linspace(0, 1, 11)[:, None]
    lin = elevate_to_cubic(p0, np.zeros((1, 2, 3)), np.array([0]), p1)[0]
    quad = elevate_to_cubic(p0, np.concatenate([q, q])[None], np.array([1]), p1)[0]
    cub = elevate_to_cubic(p0, np.concatenate([c1, c2])[None], np.array([2]), p1)[0]
    bern3 = BPoly(lin[:, None, :], [0, 1])(u[:, 0])
    np.testing.assert_allclose(bern3, (1 - u) * p0 + u * p1, atol=1e-12)
    np.testing.assert_allclose(BPoly(quad[:, None, :], [0, 1])(u[:, 0]),
                               BPoly(np.stack([p0[0], q[0], p1[0]])[:, None, :], [0, 1])(u[:, 0]), atol=1e-12)
    np.testing.assert_allclose(cub, np.stack([p0[0], c1[0], c2[0], p1[0]]))


def test_from_samples_is_linear_between_rows(rng):
    t = np.array([0.0, 1.0, 3.0])
    pos = rng.normal(size=(3, 4, 3))
    plan = Plan.from_samples(["a", "b", "c", "d"], t, pos)
    np.testing.assert_allclose(plan.positions(2.0), 0.5 * (pos[1] + pos[2]), atol=1e-12)
    assert plan.drone_ids.tolist() == [0, 1, 2, 3]


@pytest.mark.parametrize("times,ctrl,match", [
    ([np.array([0.0, 1.0, 1.0])], [np.zeros((2, 4, 3))], "keypoint 2 time 1.0 s does not increase"),
    ([np.array([0.0, np.nan])], [np.zeros((1, 4, 3))], "non-finite"),
    ([np.array([0.0, 1.0])], [np.full((1, 4, 3), np.inf)], "non-finite"),
    ([np.zeros(0)], [np.zeros((0, 4, 3))], "no keypoints"),
    ([np.array([0.0, 1.0, 2.0])], [np.zeros((1, 4, 3))], "need 2 segments"),
])
def test_bad_plans_are_refused(times, ctrl, match):
    with pytest.raises(InputError, match=match) as e:
        Plan(["drone_x"], times, ctrl)
    assert "drone_x" in str(e.value) and "\n" not in str(e.value)
