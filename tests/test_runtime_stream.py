"""Streamed runtime: same results as step-by-step, frames in order, errors surface, graphs recapture."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from liswarm.config import Config
from liswarm.errors import InputError
from liswarm.frame import Frame
from liswarm.runtime import CapturableDetector, PinnedRing, StreamedRunner


def _frames(sizes, *, seed=0):
    rng = np.random.default_rng(seed)
    out = []
    for i, n in enumerate(sizes):
        centres = rng.uniform(-20, 20, (max(n // 40, 1), 3)) + np.array([120.0, 0.0, 30.0])
        pts = centres[rng.integers(0, len(centres), n)] + rng.normal(0, 0.08, (n, 3))
        out.append(
            Frame.from_arrays(
                pts, reflectivity=rng.uniform(0, 255, n), offset_s=rng.uniform(0, 0.1, n), time_s=0.1 * i, index=i
            )
        )
    return out


class _Recorder:
    """Wraps a detector (a `CapturableDetector` too); keeps a copy of every frame's per-point
    cluster labels."""

    def __init__(self, detector):
        self._detector = detector
        self.device = detector.device
        self.labels = []

    @property
    def capturable(self):
        return self._detector.capturable

    def reserve(self, point_count):
        return self._detector.reserve(point_count)

    def graph_key(self):
        return self._detector.graph_key()

    def enqueue(self, points, reflectivity, offset_s, count):
        self._detector.enqueue(points, reflectivity, offset_s, count)

    def _keep(self, frame, result):
        self.labels.append((frame.index, np.array(result.labels, copy=True)))
        return result

    def detect(self, frame):  # the plain path
        return self._keep(frame, self._detector.detect(frame))

    def collect(self, frame):  # the captured path: after the graph's replay
        return self._keep(frame, self._detector.collect(frame))


class _DetectPipeline:
    """The detection half of SwarmPipeline plus a stateful host stage (a running cluster count), in
    the shape the streamed runtime drives (``detect`` on the device thread, ``process`` after)."""

    def __init__(self, device="cpu"):
        from liswarm.stages.detect import Detector

        self.config = Config()
        self.device = device
        self.detector = Detector.from_config(self.config, device=device)
        self.seen = 0

    def detect(self, frame):
        return self.detector.detect(frame)

    def process(self, frame, detection):
        self.seen += detection.clusters.cluster_count
        return frame.index, detection.clusters.cluster_count, detection.clusters.centroid.copy(), self.seen

    def step(self, frame):
        return self.process(frame, self.detect(frame))


def _simulation(device, drones=16, seconds=0.8, seed=3):
    from liswarm.sim import ScenarioConfig, simulate

    return simulate(ScenarioConfig(drones=drones, birds=2, seconds=seconds, seed=seed), device=device)


def _assert_same_result(a, b):
    assert a.index == b.index and a.time_s == b.time_s
    da, db = a.detections, b.detections
    for name in ("position", "time_s", "size", "points", "label", "score", "cluster"):
        np.testing.assert_array_equal(np.asarray(getattr(da, name)), np.asarray(getattr(db, name)), err_msg=name)
    assert len(a.tracks) == len(b.tracks)
    for ta, tb in zip(a.tracks, b.tracks):
        assert (ta.track_id, ta.state, ta.label) == (tb.track_id, tb.state, tb.label)
        np.testing.assert_array_equal(np.asarray(ta.position), np.asarray(tb.position))
        np.testing.assert_array_equal(np.asarray(ta.velocity), np.asarray(tb.velocity))
    assert [(f.kind, f.track_id, f.time_s) for f in a.faults] == [(f.kind, f.track_id, f.time_s) for f in b.faults]
    assert (a.points_in, a.points_clustered) == (b.points_in, b.points_clustered)


def test_streamed_equals_step_on_simulated_show(device):
    from liswarm.pipeline import SwarmPipeline

    frames = list(_simulation(device).frames())
    plain = SwarmPipeline(Config(), device=device)
    plain.detector = rec_plain = _Recorder(plain.detector)
    expected = [plain.step(f) for f in frames]

    # the streamed run renders its frames lazily on the feeder thread (ray casting in Warp there)
    rendered = []

    def lazy():
        for frame in _simulation(device).frames():
            rendered.append(frame)
            yield frame

    streamed = SwarmPipeline(Config(), device=device)
    streamed.detector = rec_streamed = _Recorder(streamed.detector)
    assert isinstance(rec_streamed, CapturableDetector)
    runner = StreamedRunner(streamed, ring_size=2)
    got = list(runner.run(lazy()))

    assert [r.index for r in got] == [f.index for f in frames]
    for a, b in zip(frames, rendered):  # the simulator is deterministic: same input both ways
        np.testing.assert_array_equal(a.points, b.points)
    assert sum(len(r.tracks) for r in expected) > 0  # the scene really has tracks to compare
    assert sum(len(r.detections.points) for r in expected) > 0
    for a, b in zip(expected, got):
        _assert_same_result(a, b)
    assert len(rec_plain.labels) == len(rec_streamed.labels) == len(frames)
    for (ia, la), (ib, lb) in zip(rec_plain.labels, rec_streamed.labels):
        assert ia == ib
        np.testing.assert_array_equal(la, lb)
    assert runner.stats.frames == len(frames)
    assert runner.stats.mode == "captured" and runner.stats.graph_replays == len(frames)
    assert 1 <= runner.stats.graph_captures < len(frames)


class _PlainOnly:
    """Hides the capture protocol: the runtime falls back to ``detect`` on its device thread."""

    def __init__(self, detector):
        self.detect, self.device = detector.detect, detector.device


@pytest.mark.parametrize("path", ["captured", "plain"])
def test_frames_in_order_none_dropped_with_growth_and_slow_source(device, path):
    sizes = [300, 4000, 150, 9000, 9000, 20, 12000, 500]  # slots and detector buffers must grow

    def slow(frames):
        for f in frames:
            time.sleep(0.01)
            yield f

    frames = _frames(sizes)
    plain = _DetectPipeline(device)
    expected = [plain.step(f) for f in frames]
    pipeline = _DetectPipeline(device)
    if path == "plain":
        pipeline.detector = _PlainOnly(pipeline.detector)
    runner = StreamedRunner(pipeline, ring_size=2, capacity=256)
    assert runner.stats.mode == path
    got = list(runner.run(slow(frames)))
    assert [g[0] for g in got] == list(range(len(sizes)))
    for a, b in zip(expected, got):
        assert a[1] == b[1] and a[3] == b[3]
        np.testing.assert_array_equal(a[2], b[2])
    assert runner.stats.slot_growths >= 1


class _SlowReader(_DetectPipeline):
    """A host stage that reads the per-point host copies only after the next frame's detection
    has had time to overwrite the detector's buffers."""

    def process(self, frame, detection):
        time.sleep(0.05)
        return frame.index, np.array(detection.points, copy=True), np.array(detection.labels, copy=True)


def test_host_stage_reading_late_sees_its_own_frame(device):
    frames = _frames([3000, 2500, 3500, 2000, 3000], seed=7)
    plain = _SlowReader(device)
    expected = [plain.step(f) for f in frames]
    got = list(StreamedRunner(_SlowReader(device)).run(frames))
    for (ia, pa, la), (ib, pb, lb) in zip(expected, got):
        assert ia == ib
        np.testing.assert_array_equal(pa, pb)
        np.testing.assert_array_equal(la, lb)


def test_ring_of_three_and_rerun_reuses_slots(device):
    frames = _frames([400] * 7, seed=5)
    runner = StreamedRunner(_DetectPipeline(device), ring_size=3)
    first = [g[1] for g in runner.run(frames[:3])]
    second = [g[1] for g in runner.run(frames[3:])]
    plain = _DetectPipeline(device)
    assert first + second == [plain.step(f)[1] for f in frames]
    assert runner.ring.free_count == 3


def test_source_error_is_raised_not_hung(device):
    frames = _frames([200] * 5)

    def broken():
        yield from frames[:3]
        raise ValueError("reader: frame 3 is corrupt")

    runner = StreamedRunner(_DetectPipeline(device), timeout_s=30)
    seen = []
    t0 = time.perf_counter()
    with pytest.raises(ValueError, match="frame 3 is corrupt"):
        for g in runner.run(broken()):
            seen.append(g[0])
    assert seen == [0, 1, 2]
    assert time.perf_counter() - t0 < 20


def test_source_item_that_is_not_a_frame_raises_input_error(device):
    runner = StreamedRunner(_DetectPipeline(device), timeout_s=30)
    with pytest.raises(InputError, match="expected liswarm.Frame"):
        list(runner.run([_frames([50])[0], "not a frame"]))


def test_stage_error_on_the_device_thread_is_raised(device):
    class Failing(_DetectPipeline):
        def __init__(self):
            super().__init__(device)
            inner = self.detector

            class Boom:
                device = inner.device

                def detect(self, frame):
                    if frame.index == 2:
                        raise RuntimeError("detector exploded")
                    return inner.detect(frame)

            self.detector = Boom()

    runner = StreamedRunner(Failing(), timeout_s=30)
    with pytest.raises(RuntimeError, match="detector exploded"):
        list(runner.run(_frames([100] * 4)))


def test_consumer_stopping_early_stops_threads(device):
    def endless():
        i = 0
        rng = np.random.default_rng(0)
        while True:
            yield Frame.from_arrays(rng.uniform(0, 50, (64, 3)), index=i, time_s=i * 0.1)
            i += 1

    before = {t.ident for t in threading.enumerate()}
    runner = StreamedRunner(_DetectPipeline(device), timeout_s=30)
    gen = runner.run(endless())
    got = [next(gen)[0] for _ in range(4)]
    gen.close()
    assert got == [0, 1, 2, 3]
    deadline = time.time() + 10
    while time.time() < deadline and any(
        t.ident not in before and t.name.startswith("liswarm-") and t.is_alive() for t in threading.enumerate()
    ):
        time.sleep(0.05)
    alive = [t for t in threading.enumerate() if t.is_alive()]
    assert not any(t.ident not in before and t.name.startswith("liswarm-") for t in alive)
    assert runner.ring.free_count == runner.ring_size


def test_bad_ring_size():
    with pytest.raises(InputError, match="ring_size"):
        StreamedRunner(_DetectPipeline(), ring_size=1)
    with pytest.raises(InputError, match="ring_size"):
        PinnedRing(0)


def test_ring_release_twice_is_an_error():
    ring = PinnedRing(2, capacity=16, pinned=False)
    slot = ring.acquire(timeout=1)
    ring.release(slot)
    with pytest.raises(RuntimeError, match="released twice"):
        ring.release(slot)


def test_slot_fill_grows_and_view_matches_frame():
    ring = PinnedRing(2, capacity=8, pinned=False)
    slot = ring.acquire(timeout=1)
    frame = _frames([100])[0]
    assert slot.fill(frame) is True and slot.capacity >= 100
    np.testing.assert_array_equal(slot.view.points, frame.points)
    # the view and the Warp staging array are the same memory (what the DMA copy reads)
    np.testing.assert_array_equal(slot.points.numpy()[:100], frame.points)
    np.testing.assert_array_equal(slot.view.offset_s, frame.offset_s)
    assert slot.count.numpy()[0] == 100 and slot.view.index == frame.index
    assert slot.holds(slot.view.points) and not slot.holds(frame.points)


def test_capture_lock_is_exclusive_against_shared_holders():
    from liswarm.runtime import CaptureLock

    lock, order = CaptureLock(), []
    entered = threading.Event()

    def reader():
        with lock.shared():
            entered.set()
            time.sleep(0.2)
            order.append("reader done")

    t = threading.Thread(target=reader)
    t.start()
    entered.wait(5)
    with lock:  # exclusive: waits for the reader
        order.append("capture")
    t.join(5)
    assert order == ["reader done", "capture"]
    with lock.shared(), lock.shared():  # shared holders do not block each other
        pass
