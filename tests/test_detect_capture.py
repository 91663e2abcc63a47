"""The capturable detection path: device counts, capacity-wide launches, one graph per capacity.

Every frame goes through `Detector.detect` (plain: host counts, launches sized to them) and through
the capturable path (`reserve` / `enqueue` / `collect`), run directly and as a captured, replayed
graph (`wp.ScopedCapture`; Warp records graphs on the CPU too). Both must give identical labels,
cluster tables and reports, and agree with scikit-learn and numpy references.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import warp as wp
from sklearn.cluster import DBSCAN as SkDBSCAN

import liswarm
from liswarm.config import Config
from liswarm.device import init_warp
from liswarm.errors import InputError
from liswarm.kernels import preprocess as preprocess_kernels

init_warp()
wp.set_module_options({"enable_backward": False})

_COLUMNS = ("count", "centroid", "bbox_min", "bbox_max", "reflectivity_mean", "reflectivity_max", "covariance",
            "range_m", "offset_first_s", "offset_last_s", "offset_mean_s")


def _scene(rng, drones, ground, *, per_drone=40, birds=0, index=0):
    """A shuffled frame: noisy ground 1.8 m below the sensor, drones 20-50 m up, optional strays."""
    parts = [np.column_stack([rng.uniform(-60, 60, (ground, 2)), rng.normal(-1.8, 0.02, ground)])]
    centres = rng.uniform([10, -20, 20], [60, 20, 50], (drones, 3))
    parts.append((centres[:, None, :] + rng.uniform(-0.15, 0.15, (drones, per_drone, 3))).reshape(-1, 3))
    parts.append(rng.uniform([-50, -50, 5], [50, 50, 60], (birds, 3)))
    pts = np.concatenate(parts)
    pts = pts[rng.permutation(len(pts))]
    refl = rng.uniform(5, 200, len(pts))
    refl[rng.random(len(pts)) < 0.1] = np.nan
    return liswarm.Frame.from_arrays(pts, reflectivity=refl, offset_s=rng.uniform(0, 0.1, len(pts)), index=index)


def _config(**pre):
    cfg = Config()
    cfg.cluster.eps_m, cfg.cluster.min_points = 0.3, 3
    for key, value in pre.items():
        setattr(cfg.preprocess, key, value)
    return cfg


def _assert_same(a, b, device):
    """Identical on the CPU; on CUDA float64 atomics sum in any order, so sums may differ in the last bit."""
    np.testing.assert_array_equal(a.labels, b.labels)
    np.testing.assert_array_equal(a.points, b.points)
    np.testing.assert_array_equal(a.offset_s, b.offset_s)
    assert a.clusters.cluster_count == b.clusters.cluster_count
    exact = device == "cpu"
    for name in _COLUMNS:
        x, y = getattr(a.clusters, name), getattr(b.clusters, name)
        if exact or name in ("count", "bbox_min", "bbox_max", "reflectivity_max", "offset_first_s", "offset_last_s"):
            np.testing.assert_array_equal(x, y, err_msg=name)
        else:
            np.testing.assert_allclose(x, y, rtol=1e-6, atol=1e-7, err_msg=name)
    pa, pb = a.report.ground_plane, b.report.ground_plane
    assert dataclasses.replace(a.report, ground_plane=None) == dataclasses.replace(b.report, ground_plane=None)
    assert (pa is None) == (pb is None)
    if pa is not None:
        np.testing.assert_allclose(pa[0], pb[0], rtol=0, atol=1e-12 if exact else 1e-9)
        np.testing.assert_allclose(pa[1], pb[1], rtol=0, atol=1e-12 if exact else 1e-9)


def _check_against_references(res, eps=0.3, min_points=3):
    # labels on the clustered points equal scikit-learn's; rows agree with the points
    ref = SkDBSCAN(eps=eps, min_samples=min_points).fit(res.points).labels_ if len(res.points) else np.zeros(0)
    np.testing.assert_array_equal(res.labels, ref)
    for c in range(res.clusters.cluster_count):
        idx = res.cluster_indices(c)
        assert len(idx) == res.clusters.count[c]
        np.testing.assert_allclose(res.clusters.centroid[c], res.points[idx].astype(np.float64).mean(0), atol=1e-4)


# big first (stale rows past later counts), empty, tiny, growth past the capacity twice
_SIZES = [(40, 4000), (3, 300), (0, 0), (1, 2), (70, 7000), (12, 900), (120, 12000), (5, 600)]



def _replay_captured(det, frame, graphs: dict, device) -> None:
    """Uploads ``frame`` and replays the detector's graph for its capacities (captured once per key)."""
    det.upload(frame)
    if det.graph_key() not in graphs:
        with wp.ScopedCapture(device=device) as capture:
            det.enqueue(det.points_in, det.refl_in, det.offset_in, det.count_in)
        graphs[det.graph_key()] = capture.graph
    wp.capture_launch(graphs[det.graph_key()])

def test_enqueue_equals_plain_across_sizes_and_growth(device, rng):
    from liswarm.stages.detect import Detector

    frames = [_scene(rng, d, g) for d, g in _SIZES]
    plain, enq = (Detector.from_config(_config(), capacity=2000, device=device) for _ in range(2))
    assert enq.capturable
    for frame in frames:
        a, b = plain.detect(frame), enq.detect_enqueued(frame)
        _assert_same(a, b, device)
        _check_against_references(b)
        assert b.report.input_points == frame.point_count
    assert enq.preprocess.capacity >= 12000 + 120 * 40


def test_captured_graph_replays_every_size_and_recaptures_on_growth(device, rng):
    from liswarm.stages.detect import Detector

    frames = [_scene(rng, d, g, birds=20) for d, g in _SIZES]
    plain, det = (Detector.from_config(_config(), capacity=2000, device=device) for _ in range(2))
    graphs, captures = {}, 0
    for frame in frames:
        det.upload(frame)
        key = det.graph_key()
        if key not in graphs:
            with wp.ScopedCapture(device=device) as capture:
                det.enqueue(det.points_in, det.refl_in, det.offset_in, det.count_in)
            graphs[key], captures = capture.graph, captures + 1
        wp.capture_launch(graphs[key])
        got, want = det.collect(frame), plain.detect(frame)
        _assert_same(want, got, device)
        _check_against_references(got)
    assert 2 <= captures < len(frames)  # recaptured only when a frame outgrew the buffers
    # the later stages are sized by their own counts (ground removed, voxels), not the input's
    assert det.downsample.capacity < det.preprocess.capacity and det.cluster.capacity < det.preprocess.capacity


def test_too_many_clusters_grow_the_reducer_and_change_the_key(device, rng):
    from liswarm.stages.detect import Detector

    frame = _scene(rng, 150, 500, per_drone=8)  # ~150 clusters, the reducer starts with 16 rows
    det = Detector.from_config(_config(), capacity=256, device=device)
    plain = Detector.from_config(_config(), capacity=256, device=device)
    det.upload(frame)
    assert det.reduce.capacity < 150
    key = det.graph_key()
    det.enqueue(det.points_in, det.refl_in, det.offset_in, det.count_in)
    got = det.collect(frame)
    assert got.clusters.cluster_count > 100 and det.reduce.capacity >= got.clusters.cluster_count
    _assert_same(plain.detect(frame), got, device)
    assert det.reserve(frame.point_count) is True  # the growth is reported once ...
    assert det.reserve(frame.point_count) is False  # ... and only once
    assert det.graph_key() != key


@pytest.mark.parametrize("pre", [
    {"ground_enabled": False, "outlier_min_neighbors": 2, "outlier_radius_m": 0.5},  # hash grid in the graph
    {"reflectivity_min": 30.0, "max_range_m": 45.0},
])
def test_other_preprocess_settings_and_no_downsampling(device, rng, pre):
    from liswarm.stages.detect import Detector

    cfg = _config(**pre)
    cfg.downsample.enabled = False
    frames = [_scene(rng, d, g, birds=30) for d, g in [(30, 2000), (4, 100), (50, 3000)]]
    plain, det = (Detector.from_config(cfg, capacity=500, device=device) for _ in range(2))
    graphs = {}
    for frame in frames:
        _replay_captured(det, frame, graphs, device)
        got = det.collect(frame)
        _assert_same(plain.detect(frame), got, device)
        _check_against_references(got)
    assert sum(got.report.removed.values()) > 0


def test_device_plane_refit_equals_numpy_eigh(device, rng):
    # the refit kernel (Jacobi, one thread) against the host reference (numpy eigh)
    from liswarm.kernels import preprocess as k
    from liswarm.stages.preprocess import fit_plane_from_moments, ground_from_state

    for trial in range(12):
        tilt = np.radians(rng.uniform(0, 25))
        normal = np.array([np.sin(tilt), 0.0, np.cos(tilt)])
        d = rng.uniform(0.5, 30)
        noise = [0.02, 0.002, 1.0, 0.0][trial % 4]  # 0: exactly planar
        u, v = np.cross(normal, [0, 1.0, 0]), [0, 1.0, 0]
        uv = rng.uniform(-50, 50, (500, 2))
        pts = -d * normal + uv[:, :1] * u + uv[:, 1:] * v + rng.normal(0, noise, (500, 1)) * normal
        origin = (-d * normal).astype(np.float32).astype(np.float64)
        q = pts.astype(np.float32).astype(np.float64) - origin
        moments = np.concatenate([[len(q)], q.sum(0), [(q[:, a] * q[:, b]).sum() for a, b in
                                                       ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))]])
        ground = wp.array(np.r_[normal, d, 1.0, 0, 0, 0], dtype=wp.float64, device=device)
        wp.launch(k.fit_ground_plane, dim=1, inputs=[wp.array(moments, dtype=wp.float64, device=device), 100.0],
                  outputs=[ground], device=device)
        got, inliers = ground_from_state(ground.numpy())
        want = fit_plane_from_moments(moments, origin)
        assert got is not None and want is not None and inliers == 500
        np.testing.assert_allclose(got[0], want[0], rtol=0, atol=1e-9, err_msg=f"trial {trial}")
        assert abs(got[1] - want[1]) < 1e-9
        assert np.degrees(np.arccos(min(1.0, got[0] @ normal))) < (1.0 if noise < 1 else 20.0)


@wp.kernel
def _eigenvectors(
    matrices: wp.array(dtype=wp.mat33d),
    # outputs
    vectors_out: wp.array(dtype=wp.vec3d),
):
    i = wp.tid()
    vectors_out[i] = preprocess_kernels._smallest_eigenvector(matrices[i])


def test_jacobi_smallest_eigenvector_against_numpy(device, rng):
    # random, diagonal, repeated and rank-deficient symmetric matrices; the vector must be a unit
    # eigenvector of the smallest eigenvalue (unique up to sign, or any in a repeated eigenspace)
    mats = []
    for _ in range(40):
        q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
        mats.append(q @ np.diag(rng.uniform(0, 1, 3) * 10.0 ** rng.integers(-6, 4, 3)) @ q.T)
    mats += [np.diag([3.0, 1.0, 2.0]), np.eye(3), np.diag([5.0, 5.0, 1e-9]), np.outer([1, 2, 3.0], [1, 2, 3.0]),
             np.zeros((3, 3))]
    mats = np.array(mats)
    mats = (mats + mats.transpose(0, 2, 1)) / 2
    out = wp.zeros(len(mats), dtype=wp.vec3d, device=device)
    wp.launch(_eigenvectors, dim=len(mats), inputs=[wp.array(mats, dtype=wp.mat33d, device=device)], outputs=[out],
              device=device)
    for a, v in zip(mats, out.numpy()):
        lam = np.linalg.eigvalsh(a)
        scale = max(abs(lam).max(), 1e-300)
        assert abs(np.linalg.norm(v) - 1) < 1e-12
        np.testing.assert_allclose(a @ v, lam[0] * v, rtol=0, atol=1e-12 * scale)


def test_device_refit_rejects_too_few_inliers_and_too_deep(device):
    from liswarm.kernels import preprocess as k
    from liswarm.stages.preprocess import ground_from_state

    # three points at z = -51 (origin z = -1): a plane 51 m down, deeper than 40 m
    deep = np.r_[3.0, 0, 0, -150.0, 1.0, 0, 0, 1.0, 0, 7500.0]
    for moments, depth in [(np.r_[2.0, np.zeros(9)], 100.0), (deep, 40.0)]:
        ground = wp.array(np.r_[0, 0, 1.0, 1.0, 1.0, 0, 0, 0], dtype=wp.float64, device=device)
        wp.launch(k.fit_ground_plane, dim=1, inputs=[wp.array(moments, dtype=wp.float64, device=device), depth],
                  outputs=[ground], device=device)
        assert ground_from_state(ground.numpy()) == (None, 0)


def test_collect_checks_the_frame_and_enqueue_checks_the_config(device, rng):
    from liswarm.runtime import is_capturable
    from liswarm.stages.detect import Detector

    det = Detector.from_config(_config(), capacity=500, device=device)
    assert is_capturable(det)
    a, b = _scene(rng, 3, 100), _scene(rng, 4, 100)
    det.upload(a)
    det.enqueue(det.points_in, det.refl_in, det.offset_in, det.count_in)
    with pytest.raises(RuntimeError, match="device worked on"):
        det.collect(b)
    # the cell margin grows with the bound (1e-6 of it), so the sorted-cell keys always fit 21 bits
    from liswarm.stages.cluster import DBSCAN

    assert DBSCAN(1e-4, 3, capacity=8, device=device).supports_device_count(4000.0)
    assert not DBSCAN(0.3, 3, capacity=8, device=device, neighbor_search="hashgrid").supports_device_count(400.0)
    with pytest.raises(InputError, match="expected a liswarm.Frame"):
        det.detect_enqueued(np.zeros((3, 3), np.float32))


class _DetectOnly:
    """A pipeline of the detection stages alone, in the shape the streamed runtime drives."""

    def __init__(self, device, capacity):
        from liswarm.stages.detect import Detector

        self.config, self.device = _config(), device
        self.detector = Detector.from_config(self.config, capacity=capacity, device=device)

    def detect(self, frame):
        return self.detector.detect(frame)

    def process(self, frame, res):
        return frame.index, res.labels.copy(), res.points.copy(), res.clusters, res.report

    def step(self, frame):
        return self.process(frame, self.detect(frame))


def test_streamed_runtime_replays_the_detector_graph(device, rng):
    # the runtime (liswarm/runtime) drives the protocol: pinned ring, uploads, one graph per capacity
    from liswarm.runtime import StreamedRunner

    frames = [_scene(rng, d, g, index=i) for i, (d, g) in enumerate(_SIZES)]
    plain = _DetectOnly(device, 2000)
    want = [plain.step(f) for f in frames]
    runner = StreamedRunner(_DetectOnly(device, 2000), ring_size=2, capacity=1000)
    got = list(runner.run(frames))
    assert runner.stats.mode == "captured"
    assert [g[0] for g in got] == list(range(len(frames)))
    for (_, la, pa, ta, ra), (_, lb, pb, tb, rb) in zip(want, got):
        np.testing.assert_array_equal(la, lb)
        np.testing.assert_array_equal(pa, pb)
        assert ta.cluster_count == tb.cluster_count
        np.testing.assert_array_equal(ta.count, tb.count)
        np.testing.assert_allclose(ta.centroid, tb.centroid, rtol=1e-6, atol=1e-6)
        assert ra.cluster_count == rb.cluster_count and ra.removed == rb.removed
    assert runner.stats.graph_replays == len(frames)
    assert runner.stats.graph_captures < len(frames)


def test_simulated_show_frames_identical_through_both_paths(device):
    # sensor-like frames (ray-cast simulator, default config): plain vs captured graph
    from liswarm.sim import ScenarioConfig, simulate
    from liswarm.stages.detect import Detector

    frames = list(simulate(ScenarioConfig(drones=16, birds=2, seconds=0.5, seed=3), device=device).frames())
    plain, det = (Detector.from_config(Config(), capacity=1024, device=device) for _ in range(2))
    graphs = {}
    for frame in frames:
        _replay_captured(det, frame, graphs, device)
        got, want = det.collect(frame), plain.detect(frame)
        _assert_same(want, got, device)
        assert got.report.ground_plane is not None and got.clusters.cluster_count > 0
