"""Range-adaptive accumulation: frames by range, motion compensation, the gather kernel."""

from __future__ import annotations

import numpy as np
import pytest

from liswarm.config import AccumulateConfig
from liswarm.errors import InputError
from liswarm.recognition.samples import pad_point_sets
from liswarm.stages.accumulate import Accumulator

from detections import detection


def _frame(rng, centres, counts, spread=0.1):
    pts = np.concatenate([c + rng.normal(0, spread, (k, 3)) for c, k in zip(centres, counts)]).astype(np.float32)
    labels = np.concatenate([np.full(k, i) for i, k in enumerate(counts)]).astype(np.int32)
    refl = rng.uniform(0, 255, len(pts)).astype(np.float32)
    return pts, refl, labels


def test_frames_follow_the_range_bands(device, rng):
    acc = Accumulator.from_config(AccumulateConfig(), device=device)  # edges 50/100/150 → 1/3/5/10 frames
    centres = np.array([[30.0, 0, 5], [70.0, 5, 5], [120.0, -5, 8], [200.0, 10, 10]])
    counts = [7, 5, 4, 2]
    for f in range(12):
        out = acc.update(detection(*_frame(rng, centres, counts), device=device), 0.1 * f)
    assert out.frames.tolist() == [1, 3, 5, 10]
    assert out.point_total.tolist() == [7, 15, 20, 20]
    np.testing.assert_allclose(out.centroid, centres, atol=0.15)
    assert acc.frames_for_range([10, 49.9, 50, 99, 100, 149, 150, 500]).tolist() == [1, 1, 3, 3, 5, 5, 10, 10]
    forced = acc.update(detection(*_frame(rng, centres, counts), device=device), 1.2, frames=10)
    assert forced.frames.tolist() == [10, 10, 10, 10]


def test_history_is_shorter_at_the_start(device, rng):
    acc = Accumulator.from_config(AccumulateConfig(), device=device)
    c = np.array([[250.0, 0, 10]])
    for f in range(3):
        out = acc.update(detection(*_frame(rng, c, [3]), device=device), 0.1 * f)
    assert out.frames.tolist() == [3] and out.point_total.tolist() == [9]


def test_motion_compensation_removes_smear(device, rng):
    speed = 15.0  # m/s along y: 1.35 m over 10 frames
    spreads = {}
    for mc in (False, True):
        acc = Accumulator.from_config(AccumulateConfig(motion_compensation=mc), device=device)
        local = np.random.default_rng(5)
        for f in range(10):
            c = np.array([[180.0, speed * 0.1 * f, 20.0]])
            out = acc.update(detection(*_frame(local, c, [6], spread=0.05), device=device), 0.1 * f)
        p = out.numpy_points()[0, : out.counts[0], :3]
        spreads[mc] = p[:, 1].std()
        if mc:
            np.testing.assert_allclose(out.velocity[0], [0, speed, 0], atol=0.5)
    assert out.frames[0] == 10
    assert spreads[False] > 0.35  # a streak of uniformly spaced copies
    assert spreads[True] < 0.1  # back to the object's own size
    assert spreads[True] < spreads[False] / 4


def test_gather_kernel_matches_host_reference(device, rng):
    # one frame, no history: the kernel's sampling must equal pad_point_sets on the same sets
    counts = [1, 5, 64, 65, 300]
    centres = rng.uniform(-50, 50, (len(counts), 3)) + [100, 0, 0]
    pts, refl, labels = _frame(rng, centres, counts)
    refl[labels == 1] = np.nan  # a cluster without intensity
    acc = Accumulator.from_config(AccumulateConfig(sample_points=64), device=device)
    out = acc.update(detection(pts, refl, labels, device=device), 0.0)
    sets = [np.c_[pts[labels == i], refl[labels == i]] for i in range(len(counts))]
    ref = pad_point_sets(sets, 64)
    got = out.numpy_points()
    assert got.shape == (5, 64, 4)
    np.testing.assert_allclose(got[..., :3], ref.points[..., :3], atol=1e-4)
    np.testing.assert_array_equal(np.isnan(got[..., 3]), np.isnan(ref.points[..., 3]))
    np.testing.assert_allclose(np.nan_to_num(got[..., 3]), np.nan_to_num(ref.points[..., 3]))
    assert out.counts.tolist() == [1, 5, 64, 64, 64] and out.point_total.tolist() == counts


def test_association_gate_and_noise(device, rng):
    acc = Accumulator.from_config(AccumulateConfig(range_edges_m=(), frames=(3,), gate_m=1.0), device=device)
    pts, refl, labels = _frame(rng, np.array([[60.0, 0, 5]]), [4])
    acc.update(detection(pts, refl, labels, device=device), 0.0)
    # the next frame's cluster is 5 m away: outside the gate, so no history is used;
    # noise points (label -1) are never gathered
    pts2, refl2, labels2 = _frame(rng, np.array([[60.0, 5.0, 5]]), [4])
    noise = rng.uniform(0, 1, (3, 3)).astype(np.float32)
    refl3 = np.r_[refl2, [1, 2, 3]].astype(np.float32)
    out = acc.update(detection(np.r_[pts2, noise], refl3, np.r_[labels2, [-1, -1, -1]], device=device), 0.1)
    assert out.frames.tolist() == [1] and out.point_total.tolist() == [4]


def _linked_frames(device, track, cfg=None):
    """frames used by the last cluster of a one-cluster sequence [(time, centre)]."""
    acc = Accumulator.from_config(cfg or AccumulateConfig(range_edges_m=(), frames=(10,)), device=device)
    for t, centre in track:
        pts = np.asarray([centre], np.float32)
        out = acc.update(detection(pts, np.zeros(1, np.float32), np.zeros(1, np.int32), device=device), t)
    return int(out.frames[0])


@pytest.mark.parametrize(
    ("track", "frames"),
    [
        # first sighting: the gate grows by 20 m/s x 0.1 s, so a fast target 3.5 m on still links
        ([(0.0, (80, 0, 5)), (0.1, (80, 3.5, 5))], 2),
        ([(0.0, (80, 0, 5)), (0.1, (80, 4.5, 5))], 1),
        # ... up to 6 m, however long it went unseen
        ([(0.0, (80, 0, 5)), (0.5, (80, 5.5, 5))], 2),
        ([(0.0, (80, 0, 5)), (0.5, (80, 6.5, 5))], 1),
        # with a velocity (10 m/s along y), 0.3 s unseen: the gate is 2 + 2 x 0.3 = 2.6 m from the prediction
        ([(0.0, (80, 0, 5)), (0.1, (80, 1, 5)), (0.2, (80, 2, 5)), (0.5, (80, 5 + 2.4, 5))], 4),
        ([(0.0, (80, 0, 5)), (0.1, (80, 1, 5)), (0.2, (80, 2, 5)), (0.5, (80, 5 + 2.8, 5))], 1),
    ],
)
def test_association_gate_grows_with_time_unseen(device, track, frames):
    assert _linked_frames(device, track) == frames


def test_bad_input(device):
    with pytest.raises(InputError, match="accumulate.frames"):
        Accumulator.from_config(AccumulateConfig(frames=(1, 3)), device=device)
    acc = Accumulator.from_config(AccumulateConfig(), device=device)
    def zeros(points: int, labels: int):
        return detection(np.zeros((points, 3), np.float32), np.zeros(points, np.float32), np.zeros(labels, np.int32),
                         device=device)

    with pytest.raises(InputError, match="labels"):
        acc.update(zeros(3, 2), 0.0)
    with pytest.raises(InputError, match="frames must be"):
        acc.update(zeros(3, 3), 0.0, frames=11)
    empty = acc.update(zeros(0, 0), 1.0)
    assert len(empty) == 0


def test_a_missed_frame_does_not_break_the_chain(device, rng):
    # a far object returns nothing in frame 2: frames 0, 1, 3, 4 still accumulate
    acc = Accumulator.from_config(AccumulateConfig(range_edges_m=(), frames=(5,)), device=device)
    for f in range(5):
        c = np.array([[220.0, 2.0 * 0.1 * f, 30.0]])
        empty = (np.zeros((0, 3), np.float32), np.zeros(0, np.float32), np.zeros(0, np.int32))
        frame = _frame(rng, c, [3]) if f != 2 else empty
        out = acc.update(detection(*frame, device=device), 0.1 * f)
    assert out.frames.tolist() == [4] and out.point_total.tolist() == [12]
    np.testing.assert_allclose(out.velocity[0], [0, 2.0, 0], atol=0.6)


def test_motion_compensation_within_a_frame(device):
    # the sensor fires each beam at its own time: a 20 m/s drone smears 2 m within one frame
    rng = np.random.default_rng(3)
    spreads = {}
    for mc in (False, True):
        acc = Accumulator.from_config(AccumulateConfig(range_edges_m=(), frames=(1,), motion_compensation=mc),
                                      device=device)
        for f in range(6):
            offsets = rng.uniform(0, 0.1, 40).astype(np.float32)
            pts = np.c_[np.full(40, 90.0), 20.0 * (0.1 * f + offsets), np.full(40, 15.0)] + rng.normal(0, 0.03, (40, 3))
            refl = np.full(40, 30, np.float32)
            frame = detection(None, pts.astype(np.float32), refl, offsets, np.zeros(40, np.int32), device=device)
            out = acc.update(frame, 0.1 * f)
        p = out.numpy_points()[0, : out.counts[0], :3]
        spreads[mc] = p[:, 1].std()
    assert spreads[False] > 0.5  # uniform over 2 m
    assert spreads[True] < 0.1


def _gate(cfg, known, dt):
    """The association gate of a candidate seen ``dt`` seconds ago (AccumulateConfig's rule)."""
    growth = cfg.gate_growth_mps if known else cfg.gate_unknown_speed_mps
    return min(cfg.gate_m + growth * dt, cfg.gate_max_m)


class _ReferenceAccumulator:
    """Straightforward per-cluster version of the accumulator's rules (loops, brute force)."""

    def __init__(self, cfg, depth):
        self.cfg, self.depth, self.history = cfg, depth, []

    def update(self, pts, refl, offs, labels, t, n):
        cfg = self.cfg
        if self.history and t <= self.history[-1]["t"]:
            self.history = []
        k = int(labels.max()) + 1 if len(labels) else 0
        members = [np.flatnonzero(labels == c) for c in range(k)]
        cen = np.array([pts[m].astype(np.float64).mean(axis=0) if len(m) else np.zeros(3) for m in members])
        cen = cen.reshape(k, 3)
        parent = [None] * k  # (age, index)
        for age in range(1, len(self.history) + 1):
            past = self.history[-age]
            open_ = [i for i in range(len(past["cen"])) if age == 1 or not past["child"][i]]
            hits = []
            for c in range(k):
                if parent[c] is None and open_:
                    pred = np.array([past["cen"][i] + past["vel"][i] * (t - past["t"]) for i in open_])
                    d = np.linalg.norm(pred - cen[c], axis=1)
                    d[d >= [_gate(cfg, past["known"][i], t - past["t"]) for i in open_]] = np.inf
                    if np.isfinite(d.min()):
                        parent[c] = (age, open_[int(d.argmin())])
                        hits.append(open_[int(d.argmin())])
            for i in hits:
                past["child"][i] = True
        cur = {"t": t, "cen": cen, "parent": parent, "child": [False] * k, "vel": np.zeros((k, 3)),
               "pts": [pts[m] for m in members], "refl": [refl[m] for m in members], "offs": [offs[m] for m in members]}
        self.history = (self.history + [cur])[-self.depth :]
        hist = self.history

        def chain(c, limit):
            steps, age, i = [], 0, c
            while i is not None and age < min(limit, len(hist)):
                steps.append((age, i))
                link = hist[-1 - age]["parent"][i]
                age, i = (age + link[0], link[1]) if link else (None, None)
            return steps

        cur["known"] = [len(chain(c, len(hist))) > 1 for c in range(k)]  # has a velocity estimate
        for c in range(k):
            steps = chain(c, len(hist))
            ts = np.array([hist[-1 - a]["t"] - t for a, _ in steps])
            ps = np.array([hist[-1 - a]["cen"][i] for a, i in steps])
            if len(steps) > 1:
                cur["vel"][c] = [np.polyfit(ts, ps[:, d], 1)[0] for d in range(3)]
        rng_m = np.linalg.norm(cen, axis=1)
        want = np.asarray(cfg.frames)[np.searchsorted(cfg.range_edges_m, rng_m, side="right")]
        out = {"frames": [], "total": [], "points": np.zeros((k, n, 4), np.float32), "centre": np.zeros((k, 3))}
        for c in range(k):
            steps = chain(c, want[c])
            v = cur["vel"][c] if cfg.motion_compensation else np.zeros(3)
            sets = [hist[-1 - a]["pts"][i] + v * (t - hist[-1 - a]["t"]) - v * hist[-1 - a]["offs"][i][:, None]
                    for a, i in steps]
            p = np.concatenate(sets)
            r = np.concatenate([hist[-1 - a]["refl"][i] for a, i in steps])
            out["frames"].append(len(steps))
            out["total"].append(len(p))
            if len(p):
                out["centre"][c] = p.mean(axis=0)
                j = np.arange(n)
                pick = (j * len(p)) // n if len(p) > n else j % len(p)
                out["points"][c, :, :3] = p[pick] - out["centre"][c]
                out["points"][c, :, 3] = r[pick]
        return out


def _moving_clusters(rng, m, max_size, times):
    """Frames (t, points, reflectivity, offsets, labels) of ``m`` clusters of 1..max_size-1
    points moving at all ranges, a quarter missing from each frame, renumbered and shuffled
    every frame, with three noise points."""
    centre = np.c_[rng.uniform(20, 240, m), rng.uniform(-60, 60, m), rng.uniform(5, 60, m)]
    vel = rng.normal(0, 4, (m, 3))
    size = rng.integers(1, max_size, m)
    for t in times:
        seen = np.flatnonzero(rng.uniform(size=m) > 0.25)
        lab_of = np.full(m, -1)
        lab_of[seen] = rng.permutation(len(seen))
        obj = np.repeat(seen, size[seen])
        pts = np.r_[centre[obj] + vel[obj] * t + rng.normal(0, 0.1, (len(obj), 3)), rng.uniform(0, 5, (3, 3))]
        labels = np.r_[lab_of[obj], [-1, -1, -1]]
        perm = rng.permutation(len(labels))
        pts, labels = pts[perm].astype(np.float32), labels[perm]
        refl = rng.uniform(0, 100, len(labels)).astype(np.float32)
        offs = rng.uniform(0, 0.1, len(labels)).astype(np.float32)
        yield t, pts, refl, offs, labels


@pytest.mark.parametrize("mc", [True, False])
def test_vectorised_path_matches_reference_on_a_multi_frame_scene(device, mc):
    # moving clusters at all ranges, points shuffled, clusters missing for some frames (older
    # predecessors), noise, and time going backwards once (reset)
    rng = np.random.default_rng(11)
    cfg = AccumulateConfig(motion_compensation=mc, sample_points=16)
    acc = Accumulator.from_config(cfg, device=device)
    ref = _ReferenceAccumulator(cfg, acc.depth)
    times = [0.1 * f for f in range(16)] + [0.05 + 0.1 * f for f in range(6)]
    for f, (t, pts, refl, offs, labels) in enumerate(_moving_clusters(rng, 40, 12, times)):
        got = acc.update(detection(None, pts, refl, offs, labels, device=device), t)
        want = ref.update(pts, refl, offs, labels, t, cfg.sample_points)
        assert got.frames.tolist() == want["frames"], f
        assert got.point_total.tolist() == want["total"], f
        np.testing.assert_allclose(got.centroid, want["centre"], atol=1e-4)
        np.testing.assert_allclose(got.velocity, np.asarray(ref.history[-1]["vel"], np.float32), atol=1e-3)
        np.testing.assert_allclose(got.numpy_points(), want["points"], atol=1e-3)
    assert max(want["frames"]) > 3  # the scene really accumulated


def test_association_kernel_matches_kdtree(device):
    # thousands of clusters: the nearest predicted cluster of the last frame within the gate,
    # as scipy's k-d tree finds it (first frame: no velocity, so predicted = centroid)
    from scipy.spatial import cKDTree

    rng = np.random.default_rng(4)
    acc = Accumulator.from_config(AccumulateConfig(gate_m=1.5, gate_unknown_speed_mps=0.0), device=device)
    cand = np.c_[rng.uniform(0, 300, 3000), rng.uniform(-80, 80, 3000), rng.uniform(0, 60, 3000)]
    queries = np.r_[cand[:2000] + rng.normal(0, 0.8, (2000, 3)), rng.uniform(-50, 350, (500, 3))]
    for t, centres in ((0.0, cand), (0.1, queries)):
        # one point per cluster: the centroid is the point (float32)
        acc.update(detection(centres.astype(np.float32), np.zeros(len(centres), np.float32), np.arange(len(centres)),
                             device=device), t)
    got, age = acc.predecessors()
    c32, q32 = cand.astype(np.float32).astype(np.float64), queries.astype(np.float32).astype(np.float64)
    dist, want = cKDTree(c32).query(q32, distance_upper_bound=1.5)
    want[~np.isfinite(dist)] = -1
    assert (got >= 0).sum() > 1000 and (got < 0).sum() > 300  # both outcomes occur
    np.testing.assert_array_equal(got, want)
    np.testing.assert_array_equal(age, np.where(want >= 0, 1, 0))


# ---- the host implementation the kernels replaced (NumPy, whole-table), kept as the reference


class _HostAccumulator:
    """The accumulator as it ran on the host before its kernels: same rules, same float sums."""

    NO_STEP = np.int64(1) << 40

    def __init__(self, cfg, depth):
        self.cfg, self.depth, self.history = cfg, depth, []

    def update(self, pts, refl, offs, labels, t, frames=None):
        if self.history and t <= self.history[-1]["t"]:
            self.history = []
        k = int(labels.max()) + 1 if len(labels) else 0
        member = labels >= 0
        sel = np.flatnonzero(member)[np.argsort(labels[member], kind="stable")]
        lab = labels[sel]
        pts4 = np.c_[pts[sel], refl[sel]].astype(np.float32)
        count = np.bincount(lab, minlength=k).astype(np.int32)
        sums = np.stack([np.bincount(lab, weights=pts4[:, d].astype(np.float64), minlength=k) for d in range(3)], 1)
        cur = {"t": t, "pts": pts4, "offs": offs[sel].astype(np.float32), "count": count,
               "start": (np.cumsum(count) - count).astype(np.int32), "sums": sums.reshape(k, 3),
               "osum": np.bincount(lab, weights=offs[sel].astype(np.float64), minlength=k),
               "cen": sums.reshape(k, 3) / np.maximum(count, 1)[:, None], "child": np.zeros(k, bool)}
        parent, page = self._associate(cur["cen"], t)
        self.history = (self.history + [cur])[-self.depth :]
        hist = self.history
        # chains: step j + 1 is step j of the parent's chain
        ages, idx = np.full((k, self.depth), self.NO_STEP), np.zeros((k, self.depth), np.int64)
        ages[:, 0], idx[:, 0] = 0, np.arange(k)
        for c in np.flatnonzero((parent >= 0) & (page < len(hist))):
            f = hist[-1 - page[c]]
            ages[c, 1:], idx[c, 1:] = f["age"][parent[c], :-1] + page[c], f["idx"][parent[c], :-1]
        cur["age"], cur["idx"] = ages, idx
        cur["vel"] = self._velocity(cur, hist)
        return self._gather(cur, hist, frames)

    def _associate(self, cen, t):
        k = len(cen)
        parent, page = np.full(k, -1), np.zeros(k, np.int64)
        for age, past in enumerate(reversed(self.history), start=1):
            open_ = np.flatnonzero(~past["child"]) if age > 1 else np.arange(len(past["count"]))
            todo = np.flatnonzero(parent < 0)
            if len(todo) == 0 or len(open_) == 0:
                continue
            pred = past["cen"][open_] + past["vel"][open_] * (t - past["t"])
            d = pred[None, :, :] - cen[todo][:, None, :]
            d2 = (d * d).sum(axis=2)
            known = past["age"][open_, 1] < self.NO_STEP
            gate = np.array([_gate(self.cfg, kn, t - past["t"]) for kn in known])
            d2[d2 >= gate[None, :] ** 2] = np.inf
            j = np.argmin(d2, axis=1)
            hit = np.isfinite(d2[np.arange(len(todo)), j])
            parent[todo[hit]], page[todo[hit]] = open_[j[hit]], age
            past["child"][open_[j[hit]]] = True
        return parent, page

    def _steps(self, cur, hist, limit):
        """Valid chain steps [K, L] below ``limit`` frames, with each step's frame and row."""
        depth = len(hist)
        ages, idx = cur["age"][:, :depth], cur["idx"][:, :depth]
        valid = ages < np.minimum(limit, depth)[:, None]
        return ages, idx, valid

    def _velocity(self, cur, hist):
        k, depth = len(cur["count"]), len(hist)
        vel = np.zeros((k, 3))
        if k == 0 or depth < 2:
            return vel
        ages, idx, valid = self._steps(cur, hist, np.full(k, depth))
        times = np.array([f["t"] - cur["t"] for f in hist[::-1]])
        a = np.where(valid, ages, 0)
        t, w = np.where(valid, times[a], 0.0), valid.astype(np.float64)
        p = [np.where(valid[:, s, None], np.array([hist[-1 - ai]["cen"][ii] if v else np.zeros(3) for ai, ii, v in
                                                    zip(a[:, s], idx[:, s], valid[:, s])]).reshape(k, 3), 0.0)
             for s in range(depth)]
        sw = w.sum(axis=1)
        tm = (w * t).sum(axis=1) / sw
        pm = w[:, 0, None] * p[0]
        for s in range(1, depth):
            pm += w[:, s, None] * p[s]
        pm /= sw[:, None]
        dt = (t - tm[:, None]) * w
        den = (dt * (t - tm[:, None])).sum(axis=1)
        num = dt[:, 0, None] * (p[0] - pm)
        for s in range(1, depth):
            num += dt[:, s, None] * (p[s] - pm)
        moving = den > 1e-12
        vel[moving] = num[moving] / den[moving, None]
        return vel

    def _gather(self, cur, hist, frames):
        cfg, n, k = self.cfg, self.cfg.sample_points, len(cur["count"])
        rng = np.linalg.norm(cur["cen"], axis=1)
        want = np.asarray(cfg.frames)[np.searchsorted(np.asarray(cfg.range_edges_m, np.float64), rng, side="right")]
        if frames is not None:
            want = np.full(k, frames)
        ages, idx, valid = self._steps(cur, hist, want)
        v = cur["vel"]
        out = {"points": np.zeros((k, n, 4), np.float32), "frames": valid.sum(axis=1), "velocity": v.astype(np.float32)}
        sums, total = np.zeros((k, 3)), np.zeros(k, np.int64)
        seg = {c: [] for c in range(k)}
        for s in range(valid.shape[1]):  # step by step in age order: the sums' order
            for c in np.flatnonzero(valid[:, s]):
                f, j = hist[-1 - ages[c, s]], idx[c, s]
                shift = v[c] * (cur["t"] - f["t"]) if cfg.motion_compensation else np.zeros(3)
                moved = shift * f["count"][j]
                if cfg.motion_compensation:
                    moved -= v[c] * f["osum"][j]
                sums[c] += f["sums"][j] + moved
                total[c] += f["count"][j]
                lo = f["start"][j]
                seg[c].append((f["pts"][lo : lo + f["count"][j]], f["offs"][lo : lo + f["count"][j]], shift))
        centre = sums / np.maximum(total, 1)[:, None]
        for c in range(k):  # the kernel's float32 arithmetic, slot by slot
            p = np.concatenate([s[0] for s in seg[c]])
            o = np.concatenate([s[1] for s in seg[c]])
            sh = np.concatenate([np.repeat(s[2][None].astype(np.float32), len(s[0]), 0) for s in seg[c]])
            if len(p) == 0:
                continue
            j = np.arange(n)
            pick = (j * len(p)) // n if len(p) > n else j % len(p)
            vc = v[c].astype(np.float32) if cfg.motion_compensation else np.zeros(3, np.float32)
            q = p[pick, :3] + sh[pick] - vc * o[pick, None] - centre[c].astype(np.float32)
            out["points"][c, :, :3], out["points"][c, :, 3] = q, p[pick, 3]
        out.update(total=total, centroid=centre.astype(np.float32),
                   range_m=np.linalg.norm(centre, axis=1).astype(np.float32))
        return out


@pytest.mark.parametrize("mc", [True, False])
def test_kernels_equal_the_host_implementation(device, mc):
    # moving clusters at all ranges, clusters missing for some frames (older predecessors),
    # noise, a forced frame count and time going backwards once (reset); bit-identical on the
    # CPU backend, to float rounding on a GPU (fused multiply-adds)
    rng = np.random.default_rng(12)
    cfg = AccumulateConfig(motion_compensation=mc, sample_points=16)
    acc = Accumulator.from_config(cfg, device=device, capacity=64, cluster_capacity=8)  # grows on the way
    ref = _HostAccumulator(cfg, acc.depth)
    times = [0.1 * f for f in range(18)] + [0.05 + 0.1 * f for f in range(5)]
    exact = device == "cpu"
    for f, (t, pts, refl, offs, labels) in enumerate(_moving_clusters(rng, 60, 14, times)):
        frames = 7 if f == 12 else None
        got = acc.update(detection(None, pts, refl, offs, labels, device=device), t, frames=frames)
        want = ref.update(pts, refl, offs, labels, t, frames)
        assert got.frames.tolist() == want["frames"].tolist(), f
        assert got.point_total.tolist() == want["total"].tolist(), f
        same = np.testing.assert_array_equal if exact else (lambda a, b: np.testing.assert_allclose(a, b, atol=1e-5))
        same(got.centroid, want["centroid"])
        same(got.range_m, want["range_m"])
        same(got.velocity, want["velocity"])
        # the points: float32 coordinates of up to ~240 m before centring, where a fused
        # multiply-add moves the result by an ulp there (1.5e-5 m)
        close = np.testing.assert_array_equal if exact else (lambda a, b: np.testing.assert_allclose(a, b, atol=1e-4))
        close(got.numpy_points(), want["points"])
    assert max(want["frames"]) > 3  # the scene really accumulated
