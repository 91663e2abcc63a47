"""Live Livox input throughput on this CPU: the packet decoder beside a bare `recv_into` loop.

In one run, on one stream of packets (SDK1 data type 2 and SDK2 data type 1, 96 points each):
  decode          `PacketDecoder.decode` over batches already in the receive buffer
  decode+frame    the same, then reorder/duplicate/loss bookkeeping and frames (`Framer`)
  recv_into       a bare loop that only reads the datagrams a sender process blasts over loopback
  receiver        `UdpReceiver` (thread: recv, decode, frame, queue) under the same blast
  paced xR        `UdpReceiver` while a sender process replays at R x one sensor's 240k points/s
                  for --paced-s seconds: packets lost, this process's CPU share (receiver thread),
                  and the delay from a frame's last packet (when the sender was due to send it) to
                  the frame coming out of the receiver
Target: the decoder sustains >= 2.4M points/s (10x one sensor's 240k). Prints a table, writes JSON.

    python benchmarks/bench_live.py --packets 20000 --json benchmarks/results/live_cpu.json
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import platform
import socket
import time
from pathlib import Path

import numpy as np

from liswarm.live.framing import Framer
from liswarm.live.packets import SLOT, PacketDecoder
from liswarm.live.receiver import UdpReceiver
from liswarm.live.replay import PacketEncoder, send_packets

POINTS = 96


def make_packets(sdk: int, count: int, *, with_times: bool = False):
    """`count` packets of a 240k points/s stream (and their send times [s] with `with_times`)."""
    rng = np.random.default_rng(5)
    n = count * POINTS
    t = 100.0 + np.arange(n) / 240_000
    pts = rng.uniform(-200, 200, (n, 3))
    pts[rng.random(n) < 0.05] = 0  # some beams without a return
    packets, send = PacketEncoder(sdk=sdk).encode(t, pts, rng.integers(0, 256, n))
    return (packets, send) if with_times else packets


def fill(packets: list[bytes], batch: int) -> list[tuple[np.ndarray, np.ndarray]]:
    out = []
    for a in range(0, len(packets), batch):
        part = packets[a : a + batch]
        buf = np.zeros((batch, SLOT), np.uint8)
        for i, d in enumerate(part):
            buf[i, : len(d)] = np.frombuffer(d, np.uint8)
        out.append((buf, np.array([len(d) for d in part])))
    return out


def bench_decode(packets, batch: int, frame: bool, repeat: int = 3) -> float:
    """Best points/s of `repeat` passes."""
    bufs = fill(packets, batch)
    best = 0.0
    for _ in range(repeat):
        dec = PacketDecoder(point_spacing_s=1 / 240_000)
        t = time.perf_counter()
        if frame:
            framer = Framer(frame_period_s=0.1)
            for _f in framer.frames(dec.decode(b, s) for b, s in bufs):
                pass
        else:
            for b, s in bufs:
                dec.decode(b, s)
        best = max(best, len(packets) * POINTS / (time.perf_counter() - t))
    return best


def _blast(port: int, packets: list[bytes], ready) -> None:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    ready.wait()
    addr = ("127.0.0.1", port)
    for p in packets:
        sock.sendto(p, addr)
    sock.close()


def bench_bare_recv(packets, batch: int) -> dict:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 64 << 20)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(0.5)
    buf = np.zeros((batch, SLOT), np.uint8)
    views = [memoryview(buf[i]) for i in range(batch)]
    ready = mp.Event()
    proc = mp.Process(target=_blast, args=(sock.getsockname()[1], packets, ready))
    proc.start()
    ready.set()
    got, t0, t1 = 0, None, None
    try:
        while True:
            sock.recv_into(views[got % batch])
            t1 = time.perf_counter()
            t0 = t1 if t0 is None else t0
            got += 1
    except TimeoutError:
        pass
    proc.join()
    sock.close()
    span = (t1 - t0) if got > 1 else float("nan")
    return {"datagrams": got, "sent": len(packets), "points_per_s": got * POINTS / span, "seconds": span}


def bench_receiver(packets, batch: int) -> dict:
    rx = UdpReceiver("127.0.0.1", 0, batch_packets=batch, idle_s=0.3, queue_frames=1000)
    ready = mp.Event()
    proc = mp.Process(target=_blast, args=(rx.port, packets, ready))
    proc.start()
    t0 = time.perf_counter()
    ready.set()
    points, last = 0, t0
    for f in rx.frames:
        if rx.stats.partial_flushes:  # the blast is over: this frame came out after the idle wait
            rx.stop()
            continue
        points += f.point_count + f.dropped_empty
        last = time.perf_counter()  # the rate counts whole frames out while the blast lasted
    proc.join()
    s = rx.stats
    return {"datagrams": s.datagrams, "sent": len(packets), "lost": s.lost, "frames_dropped": s.frames_dropped,
            "points_per_s": points / max(last - t0, 1e-9), "rcvbuf_bytes": s.rcvbuf_bytes}


def _paced(port: int, packets: list[bytes], send: np.ndarray, rate: float, ready) -> None:
    ready.wait()
    send_packets(zip(packets, send.tolist()), f"udp://127.0.0.1:{port}", rate=rate)


def bench_paced(sdk: int, rate: float, seconds: float, batch: int) -> dict:
    packets, send = make_packets(sdk, int(seconds * 2_500 * rate), with_times=True)
    rx = UdpReceiver("127.0.0.1", 0, batch_packets=batch, idle_s=0.3, queue_frames=1000)
    ready = mp.Event()
    proc = mp.Process(target=_paced, args=(rx.port, packets, send, rate, ready))
    proc.start()
    cpu0, t0 = time.process_time(), time.perf_counter()
    ready.set()
    latency = []
    for f in rx.frames:
        if rx.stats.partial_flushes:
            rx.stop()
            continue
        # the frame's last packet left the sender when its last point (just before the frame end) was due
        last_sent = t0 + (f.time_s + 0.1 - 1 / 240_000 - send[0]) / rate
        latency.append(time.perf_counter() - last_sent)
    wall, cpu = time.perf_counter() - t0 - 0.3, time.process_time() - cpu0
    proc.join()
    s = rx.stats
    return {"rate_x": rate, "points_per_s_sent": 240_000 * rate, "seconds": seconds, "sent": len(packets),
            "datagrams": s.datagrams, "lost": s.lost, "frames": s.frames, "frames_dropped": s.frames_dropped,
            "cpu_share_of_one_core": cpu / max(wall, 1e-9),
            "latency_ms_median": 1e3 * float(np.median(latency)) if latency else None,
            "latency_ms_p95": 1e3 * float(np.percentile(latency, 95)) if latency else None}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--packets", type=int, default=20_000)
    ap.add_argument("--batch", type=int, default=256)
    ap.add_argument("--paced-s", type=float, default=4.0, help="seconds of each paced replay (0: none)")
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    load_before = os.getloadavg()[0]  # the machine is shared: a busy one starves the receiver thread
    rows = []
    for sdk in (1, 2):
        packets = make_packets(sdk, args.packets)
        bare = bench_bare_recv(packets, args.batch)
        rx = bench_receiver(packets, args.batch)
        row = {"sdk": sdk, "packets": args.packets, "batch": args.batch,
               "decode_points_per_s": bench_decode(packets, args.batch, False),
               "decode_frame_points_per_s": bench_decode(packets, args.batch, True),
               "bare_recv_into": bare, "receiver": rx,
               "paced": [bench_paced(sdk, r, args.paced_s, args.batch) for r in (1.0, 10.0)] if args.paced_s else []}
        rows.append(row)
    print(f"{'sdk':>3} {'decode':>12} {'decode+frame':>13} {'recv_into':>12} {'receiver':>12}   "
          f"(points/s; receiver: datagrams got/sent, lost)")
    for r in rows:
        rx = r["receiver"]
        print(f"{r['sdk']:>3} {r['decode_points_per_s'] / 1e6:>11.2f}M {r['decode_frame_points_per_s'] / 1e6:>12.2f}M "
              f"{r['bare_recv_into']['points_per_s'] / 1e6:>11.2f}M {rx['points_per_s'] / 1e6:>11.2f}M   "
              f"{rx['datagrams']}/{rx['sent']}, lost {rx['lost']}")
    for r in rows:
        for p in r["paced"]:
            print(f"SDK{r['sdk']} paced x{p['rate_x']:g} ({p['points_per_s_sent'] / 1e6:.2f}M points/s, "
                  f"{p['seconds']:g} s): {p['datagrams']}/{p['sent']} datagrams, lost {p['lost']}, "
                  f"frames dropped {p['frames_dropped']}, "
                  f"receiver CPU {100 * p['cpu_share_of_one_core']:.0f}% of a core, last packet -> frame "
                  f"{p['latency_ms_median']:.0f} ms median, {p['latency_ms_p95']:.0f} ms p95")
    out = {"cpu": platform.processor() or platform.machine(), "cores": mp.cpu_count(), "target_points_per_s": 2.4e6,
           "load_average_1min_before_after": [load_before, os.getloadavg()[0]], "rows": rows}
    print(f"load average (1 min) before / after: {load_before:.1f} / {os.getloadavg()[0]:.1f}")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
