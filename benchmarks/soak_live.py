"""Soak and latency of a live run: a recording replayed in a loop over loopback into `run udp://`.

A sender process simulates a show (--drones, --show-s seconds), encodes it as SDK2 packets and
replays it at 1x its pace in a loop for --minutes (each loop shifted in time by the show's
length, so the sensor clock runs on), noting when it sends each frame's last packet
(CLOCK_MONOTONIC, shared by both processes). This process runs `run_pipeline` on
udp://127.0.0.1:PORT (streamed runtime, in-place outputs) and notes when each frame's tracks come
out; every 10 s it samples its resident memory (/proc/self/statm). Reports packets lost, frames
dropped, latency last packet -> tracks (median, p95) and RSS growth after the first minute.

Memory growth today comes from the whole-run history the tracker keeps for the offline table
(and the run record's rows for metrics); it is measured here, not changed.

    python benchmarks/soak_live.py --drones 150 --minutes 3 --json benchmarks/results/soak_live_150.json
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import socket
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

PAGE = os.sysconf("SC_PAGE_SIZE")


def rss_mb() -> float:
    with open("/proc/self/statm") as fh:
        return int(fh.read().split()[1]) * PAGE / 2**20


def _sender(port: int, drones: int, show_s: float, minutes: float, ready, out_path: str) -> None:
    """Replays the show in a loop; writes {frame time key: monotonic time of its last packet}."""
    from liswarm.live.replay import PacketEncoder
    from liswarm.sim import ScenarioConfig, simulate

    sim = simulate(ScenarioConfig(drones=drones, birds=5, seconds=show_s, seed=2, faults={}), device="cpu")
    frames = list(sim.frames())
    enc = PacketEncoder(sdk=2)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 8 << 20)
    last_sent: dict[int, float] = {}
    ready.set()
    wall0, loop, sent = time.monotonic(), 0, 0
    while time.monotonic() - wall0 < minutes * 60:
        shift = 1.0 + loop * show_s  # the sensor clock runs on from loop to loop
        for f in frames:
            t = shift + f.time_s + f.offset_s.astype(np.float64)
            packets, send = enc.encode(t, f.points, f.reflectivity, frame_cnt=f.index)
            for data, ts in zip(packets, send.tolist()):
                ahead = (ts - 1.0) - (time.monotonic() - wall0)
                if ahead > 0.001:
                    time.sleep(ahead)
                sock.sendto(data, ("127.0.0.1", port))
                sent += 1
            last_sent[int(round((shift + f.time_s) * 10))] = time.monotonic()
        loop += 1
    Path(out_path).write_text(json.dumps({"last_packet": last_sent, "packets": sent, "loops": loop,
                                          "points_per_frame": float(np.mean([f.point_count for f in frames]))}))


class _Probe:
    """Observer of the run: when each frame's tracks come out, and RSS every 10 s."""

    def __init__(self):
        self.done: dict[int, float] = {}
        self.rss: list[tuple[float, float]] = [(0.0, rss_mb())]
        self.t0 = time.monotonic()
        self.tracks = 0

    def on_frame(self, result) -> None:
        now = time.monotonic()
        self.done[int(round(result.time_s * 10))] = now
        self.tracks = len(result.track_frame.reported())
        if now - self.t0 - self.rss[-1][0] >= 10.0:
            self.rss.append((now - self.t0, rss_mb()))

    def finish(self, summary: dict) -> None:
        pass


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--drones", type=int, default=150)
    ap.add_argument("--show-s", type=float, default=20.0, help="length of the show replayed in a loop [s]")
    ap.add_argument("--minutes", type=float, default=3.0)
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()

    from liswarm.config import load_config
    from liswarm.outputs import run_pipeline
    from liswarm.sources import open_source

    source = open_source("udp://127.0.0.1:0", duration_s=args.minutes * 60 + 60)
    port = source.receiver.port
    ctx = mp.get_context("spawn")
    ready = ctx.Event()
    tmp = Path(tempfile.mkdtemp(prefix="soak_live-"))
    sender = ctx.Process(target=_sender, args=(port, args.drones, args.show_s, args.minutes, ready,
                                               str(tmp / "sent.json")))
    sender.start()
    probe = _Probe()

    def stop_when_sent():
        sender.join()
        time.sleep(1.0)
        source.receiver.stop()

    threading.Thread(target=stop_when_sent, daemon=True).start()
    summary = run_pipeline(source, tmp / "out", config=load_config("show"), show_progress=False, report=False,
                           observers=[probe])
    sent = json.loads((tmp / "sent.json").read_text())
    last = {int(k): v for k, v in sent["last_packet"].items()}
    lat = np.array([(probe.done[k] - last[k]) * 1e3 for k in probe.done if k in last])
    rss = np.array(probe.rss)
    after_1min = rss[rss[:, 0] >= 60.0]
    live = summary["live"]
    result = {
        "drones": args.drones, "minutes": args.minutes, "show_s": args.show_s, "loops": sent["loops"],
        "points_per_frame": sent["points_per_frame"], "packets_sent": sent["packets"],
        "packets_received": live["datagrams"], "packets_lost": live["lost"], "frames": summary["frames"],
        "frames_dropped": live["frames_dropped"], "live_tracks_at_end": probe.tracks,
        "latency_ms": {"median": float(np.median(lat)), "p95": float(np.percentile(lat, 95)), "frames": int(lat.size)}
        if lat.size else None,
        "rss_mb": [[round(t, 1), round(m, 1)] for t, m in probe.rss],
        "rss_growth_after_1min_pct": float((rss[-1, 1] / after_1min[0, 1] - 1) * 100) if len(after_1min) else None,
        "stage_ms": {k: v["median_ms"] for k, v in summary["timings"].items()},
        "loadavg": os.getloadavg(),
    }
    print(json.dumps(result, indent=1))
    if args.json:
        args.json.write_text(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
