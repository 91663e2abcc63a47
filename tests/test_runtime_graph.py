"""Graph capture and the captured-detector path of the runtime (recapture when buffers grow)."""

from __future__ import annotations

import numpy as np
import warp as wp

from liswarm.config import Config
from liswarm.device import init_warp
from liswarm.frame import Frame
from liswarm.runtime import CapturedDetect, GraphCache, StreamedRunner, is_capturable

init_warp()
wp.set_module_options({"enable_backward": False})


@wp.kernel
def _shift_and_count(
    points: wp.array(dtype=wp.vec3),
    count: wp.array(dtype=wp.int32),
    shift: wp.vec3,
    z_min: float,
    # outputs
    shifted_out: wp.array(dtype=wp.vec3),
    high_out: wp.array(dtype=wp.int32),
):
    i = wp.tid()
    if i < count[0]:
        shifted_out[i] = points[i] + shift
        if points[i][2] > z_min:
            wp.atomic_add(high_out, 0, 1)


@wp.kernel
def _zero_counter(counter_out: wp.array(dtype=wp.int32)):
    counter_out[0] = 0


class _ToyDetector:
    """Capturable in the runtime's sense: device work reads the count from the device."""

    capturable = True
    shift = wp.vec3(1.0, -2.0, 0.5)
    z_min = 0.0

    def __init__(self, device):
        self.device = device
        self.capacity = 0
        self.high = wp.zeros(1, dtype=wp.int32, device=device)
        self.reallocations = 0
        self.reserve(32)

    def reserve(self, n):
        if n <= self.capacity:
            return False
        self.capacity = max(n, int(self.capacity * 1.5) + 1)
        self.shifted = wp.zeros(self.capacity, dtype=wp.vec3, device=self.device)
        self.reallocations += 1
        return True

    def graph_key(self):
        return self.capacity

    def enqueue(self, points, reflectivity, offset_s, count):
        wp.launch(_zero_counter, dim=1, outputs=[self.high], device=self.device)
        wp.launch(_shift_and_count, dim=points.shape[0], inputs=[points, count, self.shift, self.z_min],
                  outputs=[self.shifted, self.high], device=self.device)

    def collect(self, frame):
        n = frame.point_count
        return self.shifted.numpy()[:n].copy(), int(self.high.numpy()[0])


class _ToyPipeline:
    def __init__(self, device):
        self.device = device
        self.detector = _ToyDetector(device)

        self.config = Config()

    def detect(self, frame):
        raise AssertionError("a capturable detector is driven through enqueue/collect")

    def process(self, frame, detection):
        shifted, high = detection
        return frame.index, shifted, high


def _reference(frame):
    return frame.points + np.array([1.0, -2.0, 0.5], np.float32), int((frame.points[:, 2] > 0).sum())


def _frames(sizes, seed=0):
    rng = np.random.default_rng(seed)
    return [Frame.from_arrays(rng.normal(0, 1, (n, 3)), index=i, time_s=0.1 * i) for i, n in enumerate(sizes)]


def test_graph_cache_replays_with_new_values_and_recaptures_per_key(device):
    a = wp.zeros(16, dtype=wp.vec3, device=device)
    n = wp.array([16], dtype=wp.int32, device=device)
    out = wp.zeros(16, dtype=wp.vec3, device=device)
    high = wp.zeros(1, dtype=wp.int32, device=device)
    cache = GraphCache(device=device)

    def work():
        wp.launch(_zero_counter, dim=1, outputs=[high], device=device)
        wp.launch(_shift_and_count, dim=16, inputs=[a, n, wp.vec3(0.0, 0.0, 1.0), 0.5], outputs=[out, high],
                  device=device)

    rng = np.random.default_rng(1)
    for _ in range(3):
        values = rng.normal(0, 1, (16, 3)).astype(np.float32)
        a.assign(values)
        cache.launch("k", work)
        np.testing.assert_allclose(out.numpy(), values + [0, 0, 1], rtol=0, atol=1e-6)
        assert high.numpy()[0] == int((values[:, 2] > 0.5).sum())
    assert cache.captures == 1 and cache.replays == 3
    cache.launch("other", work)
    assert cache.captures == 2


def test_graph_cache_disabled_runs_directly(device):
    out = wp.zeros(1, dtype=wp.int32, device=device)
    out.fill_(7)
    cache = GraphCache(device=device, enabled=False)
    cache.launch("k", lambda: wp.launch(_zero_counter, dim=1, outputs=[out], device=device))
    assert out.numpy()[0] == 0 and cache.captures == 0


def test_captured_runner_matches_reference_and_recaptures_on_growth(device):
    sizes = [20, 30, 30, 200, 25, 200, 700, 10]  # 200 and 700 outgrow the buffers
    frames = _frames(sizes)
    pipeline = _ToyPipeline(device)
    assert is_capturable(pipeline.detector)
    runner = StreamedRunner(pipeline, ring_size=2, capacity=16)
    assert isinstance(runner.work, CapturedDetect) and runner.stats.mode == "captured"
    got = list(runner.run(frames))
    assert [g[0] for g in got] == list(range(len(sizes)))
    for frame, (_, shifted, high) in zip(frames, got):
        ref_shifted, ref_high = _reference(frame)
        np.testing.assert_allclose(shifted, ref_shifted, rtol=0, atol=1e-6)
        assert high == ref_high
    # one graph per (detector capacity, input buffer, input capacity); far fewer than frames
    assert 2 <= runner.stats.graph_captures < len(sizes)
    assert runner.stats.graph_replays == len(sizes)


def test_captured_runner_without_graphs_gives_the_same(device):
    frames = _frames([50, 80, 400], seed=4)
    with_graph = [g[2] for g in StreamedRunner(_ToyPipeline(device), capacity=16).run(frames)]
    without = StreamedRunner(_ToyPipeline(device), capacity=16, cuda_graph=False)
    assert [g[2] for g in without.run(frames)] == with_graph == [_reference(f)[1] for f in frames]
    assert without.stats.graph_captures == 0


def test_non_capturable_detector_takes_the_plain_path():
    class Plain:
        device = "cpu"

        def detect(self, frame):
            return frame.point_count

    class Pipe:
        device, config, detector = "cpu", Config(), Plain()

        def detect(self, frame):
            return self.detector.detect(frame)

        def process(self, frame, detection):
            return frame.index, detection

    assert not is_capturable(Plain())
    runner = StreamedRunner(Pipe())
    assert runner.stats.mode == "plain"
    assert list(runner.run(_frames([5, 9, 3]))) == [(0, 5), (1, 9), (2, 3)]
