"""Skybrush .skyc plans: hand-built zips against an independent Bézier evaluation (scipy BPoly),
$ref resolution, location, the writer's round trip, and every bad-plan case."""

from __future__ import annotations

import itertools
import json
import re
import zipfile

import numpy as np
import pytest
from scipy.interpolate import BPoly

from liswarm.errors import InputError
from liswarm.plans import Plan, read_plan, read_skyc, write_skyc


def _zip(path, files: dict):
    with zipfile.ZipFile(path, "w") as zf:
        for name, doc in files.items():
            zf.writestr(name, doc if isinstance(doc, (str, bytes)) else json.dumps(doc))
    return path


def _show(drones, **extra):
    return {"version": 1, "environment": {"type": "outdoor"}, "swarm": {"drones": drones}, **extra}


def _drone(name, points, **traj):
    home = points[0][1] if points else [0, 0, 0]
    return {"type": "generic", "settings": {"name": name, "home": home,
                                           "trajectory": {"version": 1, "points": points, **traj}}}


# one drone of each kind: linear, quadratic, cubic segments, then mixed
LINEAR = [[0.0, [0, 0, 0], []], [2.0, [4, 2, 10], []], [5.0, [4, -3, 10], []]]
QUAD = [[1.0, [1, 1, 1], []], [3.0, [5, 1, 1], [[3, 6, 2]]], [4.5, [5, 0, 8], [[9, 0, 3]]]]
CUBIC = [[0.5, [0, 0, 5], []], [2.5, [6, 0, 5], [[1, 4, 5], [5, 4, 9]]], [6.0, [0, 6, 0], [[7, -2, 1], [2, 8, -3]]]]
MIXED = [[0.0, [0, 0, 0], []], [1.0, [1, 0, 0], []], [2.0, [2, 1, 0], [[2, 0, 0]]],
         [3.5, [0, 3, 2], [[3, 2, 0], [1, 4, 3]]]]


def _bpoly(points):
    """Independent evaluation: each segment's Bernstein coefficients, one BPoly per segment degree."""
    segs = []
    for (t0, p0, _), (t1, p1, inner) in itertools.pairwise(points):
        coeffs = np.array([p0, *inner, p1], float)[:, None, :]  # Bézier control points = Bernstein coefficients
        segs.append((t0, t1, BPoly(coeffs, [t0, t1])))

    def at(t):
        t = min(max(t, points[0][0]), points[-1][0])
        for t0, t1, bp in segs:
            if t0 <= t <= t1:
                return bp(t)
    return at


@pytest.fixture
def show_path(tmp_path):
    drones = [_drone(n, p) for n, p in (("lin", LINEAR), ("quad", QUAD), ("cub", CUBIC), ("mix", MIXED))]
    return _zip(tmp_path / "show.skyc", {"show.json": _show(drones)})


def test_segments_equal_bernstein_reference(show_path, rng):
    plan = read_skyc(show_path)
    assert plan.drone_names == ("lin", "quad", "cub", "mix")
    refs = [_bpoly(p) for p in (LINEAR, QUAD, CUBIC, MIXED)]
    for t in np.concatenate([rng.uniform(-1, 7, 300), [0.0, 1.0, 2.0, 2.5, 3.0, 4.5, 6.0]]):
        got = plan.positions(t)
        want = np.stack([r(t) for r in refs])
        np.testing.assert_allclose(got, want, atol=1e-9, rtol=0)
    assert plan.start_s == 0.0 and plan.end_s == 6.0
    np.testing.assert_allclose(plan.homes[2], [0, 0, 5])


def test_refs_inside_the_zip_are_resolved(tmp_path):
    drones = [
        {"$ref": "./drones/a.json#"},  # a whole drone
        {"type": "generic", "settings": {"name": "b", "trajectory": {"$ref": "./drones/b/trajectory.json#"}}},
        {"type": "generic", "settings": {"name": "c", "trajectory": {"$ref": "./drones/all.json#/c"}}},
    ]
    path = _zip(tmp_path / "refs.skyc", {
        "show.json": _show([{"$ref": "./swarm.json#/0"}, *drones[1:]]),
        "swarm.json": [drones[0]],  # a ref to a ref
        "drones/a.json": _drone("a", LINEAR),
        "drones/b/trajectory.json": {"version": 1, "points": QUAD},
        "drones/all.json": {"c": {"version": 1, "points": CUBIC}},
    })
    plan = read_plan(path)
    assert plan.drone_names == ("a", "b", "c")
    np.testing.assert_allclose(plan.positions(2.2), np.stack([_bpoly(p)(2.2) for p in (LINEAR, QUAD, CUBIC)]),
                               atol=1e-9)


def test_location_takeoff_landing_and_offset(tmp_path):
    show = _show([_drone("a", LINEAR, takeoffTime=0.5, landingTime=4.0)],
                 meta={"timestampOffset": 10.0})
    show["environment"]["location"] = {"origin": [474979000, 190402000, 120500], "orientation": 35.5}
    plan = read_skyc(_zip(tmp_path / "loc.skyc", {"show.json": show}))
    loc = plan.location
    assert (loc.latitude_deg, loc.longitude_deg, loc.amsl_m, loc.orientation_deg) == \
        pytest.approx((47.4979, 19.0402, 120.5, 35.5))
    assert plan.takeoff_s[0] == 10.5 and plan.landing_s[0] == 14.0 and plan.start_s == 10.0
    np.testing.assert_allclose(plan.positions(12.0), [[4, 2, 10]])


def test_write_then_read_round_trip(show_path, tmp_path, rng):
    plan = read_skyc(show_path)
    back = read_skyc(write_skyc(plan, tmp_path / "out.skyc"))
    assert back.drone_names == plan.drone_names
    ts = rng.uniform(-1, 7, 200)
    np.testing.assert_allclose(back.positions(ts), plan.positions(ts), atol=1e-5)
    # degrees are kept: linear segments are written without control points, quadratic with one
    with zipfile.ZipFile(tmp_path / "out.skyc") as zf:
        drones = json.loads(zf.read("show.json"))["swarm"]["drones"]
    assert [len(p[2]) for p in drones[0]["settings"]["trajectory"]["points"]] == [0, 0, 0]
    assert [len(p[2]) for p in drones[1]["settings"]["trajectory"]["points"]] == [0, 1, 1]
    assert [len(p[2]) for p in drones[3]["settings"]["trajectory"]["points"]] == [0, 0, 1, 2]


def test_write_sampled_arrays(tmp_path, rng):
    t = np.array([0.0, 0.5, 1.0])
    pos = rng.normal(size=(3, 5, 3))
    back = read_plan(write_skyc((t, pos), tmp_path / "s.skyc"))
    assert back.drone_names == tuple(f"drone_{i}" for i in range(5))
    np.testing.assert_allclose(back.positions(0.75), 0.5 * (pos[1] + pos[2]), atol=1e-5)


def _bad(tmp_path, files):
    path = _zip(tmp_path / "bad.skyc", files)
    with pytest.raises(InputError) as e:
        read_skyc(path)
    msg = str(e.value)
    assert "\n" not in msg and str(path) in msg
    return msg


def test_missing_show_json(tmp_path):
    assert "no show.json" in _bad(tmp_path, {"other.json": {}})


def test_not_a_zip(tmp_path):
    (tmp_path / "x.skyc").write_text("hello")
    with pytest.raises(InputError, match="not a zip archive"):
        read_plan(tmp_path / "x.skyc")


def test_dangling_ref_names_the_drone(tmp_path):
    drone = {"type": "generic", "settings": {"name": "d7", "trajectory": {"$ref": "./drones/d7.json#"}}}
    msg = _bad(tmp_path, {"show.json": _show([drone])})
    assert "d7" in msg and "points to nothing" in msg


def test_ref_outside_the_zip(tmp_path):
    drone = {"type": "generic", "settings": {"name": "d", "trajectory": {"$ref": "../x.json#"}}}
    assert "points to nothing" in _bad(tmp_path, {"show.json": _show([drone])})


def test_ref_cycle(tmp_path):
    assert "cycle" in _bad(tmp_path, {"show.json": _show([{"$ref": "./a.json#"}]), "a.json": {"$ref": "./a.json#"}})


def test_times_that_do_not_increase(tmp_path):
    pts = [[0.0, [0, 0, 0], []], [2.0, [1, 0, 0], []], [2.0, [2, 0, 0], []]]
    msg = _bad(tmp_path, {"show.json": _show([_drone("ok", LINEAR), _drone("late", pts)])})
    assert "'late'" in msg and "keypoint 2" in msg and "does not increase" in msg


@pytest.mark.parametrize("points,match", [
    ([[0.0, [0, 0, 0], []], [1.0, [0, float("nan"), 0], []]], "non-finite"),
    ([[0.0, [0, 0, 0], []], [float("inf"), [0, 1, 0], []]], "non-finite"),
    ([[0.0, [0, 0], []]], r"expected \[x, y, z\]"),
    ([[0.0, [0, 0, 0], []], [1.0, [0, 1, 0], [[1, 1, 1], [1, 1, 1], [1, 1, 1]]]], "at most 2 control points"),
    ([[0.0, [0, 0, 0], [[1, 1, 1]]]], "cannot have control points"),
    ([[0.0, [0, 0, 0], []], [1.0, [0, 1, 0], [[1, "a", 1]]]], "expected a number"),
    ([], "no points"),
])
def test_bad_keypoints(tmp_path, points, match):
    msg = _bad(tmp_path, {"show.json": _show([_drone("d1", points)])})
    assert "'d1'" in msg and re.search(match, msg)


def test_drone_without_trajectory(tmp_path):
    drone = {"type": "generic", "settings": {"name": "lonely", "home": [0, 0, 0]}}
    msg = _bad(tmp_path, {"show.json": _show([_drone("a", LINEAR), drone])})
    assert "'lonely'" in msg and "no trajectory" in msg


def test_wrong_versions(tmp_path):
    assert "unsupported version 2" in _bad(tmp_path, {"show.json": {**_show([_drone("a", LINEAR)]), "version": 2}})
    bad = _drone("v", LINEAR)
    bad["settings"]["trajectory"]["version"] = 3
    assert "'v'" in _bad(tmp_path, {"show.json": _show([bad])})


def test_bad_json_and_empty_swarm(tmp_path):
    assert "not valid JSON" in _bad(tmp_path, {"show.json": "{not json"})
    assert "swarm.drones" in _bad(tmp_path, {"show.json": _show([])})
    assert "appears more than once" in _bad(tmp_path, {"show.json": _show([_drone("a", LINEAR), _drone("a", QUAD)])})


def test_plan_object_written_from_plan_class(tmp_path):
    plan = Plan(["solo"], [np.array([3.0])], [np.full((1, 4, 3), 2.0)])
    back = read_skyc(write_skyc(plan, tmp_path / "solo.skyc"))
    np.testing.assert_allclose(back.positions(0.0), [[2, 2, 2]])
    np.testing.assert_allclose(back.positions(100.0), [[2, 2, 2]])
