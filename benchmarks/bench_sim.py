"""Time per simulated frame (rays cast in Warp) for several show sizes, with a trimesh baseline.

    python benchmarks/bench_sim.py --device cpu --drones 150,500,15000 --json results/sim_cpu.json

Per size: the median wall time of one frame (poses, BVH build, three kernel launches, read
back, Frame), after a warm-up frame that also compiles the kernels; the process CPU time
of a frame (on a shared, loaded host the steadier number); rays/s; points and
object points per frame. Baseline (same run, smallest size): trimesh's ray–triangle
intersector (trimesh.ray.ray_triangle, rtree-accelerated) casting the same sub-rays against
the same scene (clutter + every object posed at the frame start), on a subset of the rays,
reported as rays/s.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import sys
import time

import numpy as np


def _scene_mesh(sim, t):
    import trimesh
    from scipy.spatial.transform import Rotation

    from liswarm.sim.simulation import _library

    lib = _library()
    ob = sim._objects
    pos, quat, active, mesh = sim._motion.state(t)
    parts = []
    if sim.clutter is not None:
        parts.append(trimesh.Trimesh(sim.clutter.vertices, sim.clutter.faces, process=False))
    rots = Rotation.from_quat(quat)
    for i in np.nonzero(active)[0]:
        m = lib.meshes[mesh[i]]
        v = rots[i].apply(np.asarray(m.vertices) * ob.span_m[i]) + pos[i]
        parts.append(trimesh.Trimesh(v, m.faces, process=False))
    return trimesh.util.concatenate(parts)


def _agreement(raw, pick, loc, idx_ray) -> float:
    ref = np.full(len(pick), np.inf)
    dist = np.linalg.norm(loc - raw["origins"][pick][idx_ray], axis=1)
    np.minimum.at(ref, idx_ray, dist)
    warp_hit = raw["hit_object"][pick] != -2
    same = (np.isfinite(ref) == warp_hit)
    both = np.isfinite(ref) & warp_hit
    same[both] = np.abs(ref[both] - raw["hit_t"][pick][both]) < 0.05
    return float(same.mean())


def baseline_trimesh(sim, rays: int) -> dict:
    """trimesh on frame 0's sub-rays against the same scene posed at the frame start.

    Embree (trimesh.ray.ray_pyembree, needs the embreex package) casts every sub-ray; the
    pure-numpy ray_triangle intersector, far slower and memory-hungry on long rays over a
    big ground mesh, casts ``rays`` of them.
    """
    import trimesh

    raw = sim.render(0, raw=True)
    t0 = time.perf_counter()
    scene = _scene_mesh(sim, 0.0)
    build = time.perf_counter() - t0
    out = {"triangles": int(len(scene.faces)), "scene_build_s": build}
    try:
        from trimesh.ray.ray_pyembree import RayMeshIntersector as Embree
    except Exception:  # embreex missing
        Embree = None
    if Embree is not None:
        pick = np.arange(len(raw["origins"]))
        t0 = time.perf_counter()
        inter = Embree(scene)
        loc, idx_ray, _ = inter.intersects_location(raw["origins"], raw["directions"], multiple_hits=False)
        dt = time.perf_counter() - t0
        out["embree"] = {"rays": int(len(pick)), "seconds": dt, "rays_per_s": len(pick) / dt,
                         "agreement": _agreement(raw, pick, loc, idx_ray)}
    if rays > 0:
        rng = np.random.default_rng(0)
        pick = rng.choice(len(raw["origins"]), size=min(rays, len(raw["origins"])), replace=False)
        t0 = time.perf_counter()
        inter = trimesh.ray.ray_triangle.RayMeshIntersector(scene)
        loc, idx_ray, _ = inter.intersects_location(raw["origins"][pick], raw["directions"][pick], multiple_hits=False)
        dt = time.perf_counter() - t0
        out["ray_triangle"] = {"rays": int(len(pick)), "seconds": dt, "rays_per_s": len(pick) / dt,
                               "agreement": _agreement(raw, pick, loc, idx_ray)}
    return out


def bench_size(drones: int, *, device, frames: int, replicate: bool, seconds: float) -> dict:
    from liswarm.sim import ScenarioConfig, simulate

    t0 = time.perf_counter()
    if replicate and drones > 500:
        cfg = ScenarioConfig(drones=500, replicate_to=drones, birds=10, seconds=seconds, seed=0)
    else:
        cfg = ScenarioConfig(drones=drones, birds=10, seconds=seconds, seed=0)
    sim = simulate(cfg, device=device)
    setup = time.perf_counter() - t0
    t0 = time.perf_counter()
    sim.frame(0)  # warm-up: compile / load kernels, build meshes on the device
    warm = time.perf_counter() - t0
    times, cpu, points, obj_points = [], [], [], []
    start = max(1, sim.frame_count // 2 - frames // 2)
    for i in range(start, min(sim.frame_count, start + frames)):
        t0, c0 = time.perf_counter(), time.process_time()
        f = sim.frame(i)
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
        points.append(f.point_count)
        obj_points.append(int((f.truth >= 0).sum()))
    rays = sim.sensor.beams_per_frame * sim.sensor.beam_samples
    med = statistics.median(times)
    return {"drones": sim.plan.drone_count, "mode": "replicate" if cfg.replicate_to else "show",
            "objects": int(len(sim.objects["object_id"])), "frames_timed": len(times), "setup_s": setup,
            "warmup_s": warm, "frame_median_s": med, "frame_cpu_median_s": statistics.median(cpu),
            "frame_p95_s": float(np.percentile(times, 95)),
            "rays_per_frame": rays, "rays_per_s": rays / med, "points_per_frame": statistics.median(points),
            "object_points_per_frame": statistics.median(obj_points), "_sim": sim}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--drones", default="150,500,15000")
    ap.add_argument("--frames", type=int, default=7, help="frames timed per size (median)")
    ap.add_argument("--seconds", type=float, default=10.0, help="scenario length (frames are taken mid-show)")
    ap.add_argument("--replicate", action="store_true", help="sizes above 500 use the paper's replication mode")
    ap.add_argument("--baseline-rays", type=int, default=60,
                    help="rays cast by trimesh's numpy ray_triangle (Embree, if installed, casts all); "
                         "-1 = no baseline")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    from liswarm.device import init_warp

    wp = init_warp()
    sizes = [int(s) for s in args.drones.split(",") if s]
    results = []
    for n in sizes:
        r = bench_size(n, device=args.device, frames=args.frames, replicate=args.replicate, seconds=args.seconds)
        results.append(r)
        print(f"{n:>6} drones: {r['frame_median_s'] * 1e3:8.1f} ms/frame  ({r['rays_per_s'] / 1e6:.2f} M rays/s)",
              file=sys.stderr)
    baseline = None
    if args.baseline_rays >= 0 and results:
        baseline = baseline_trimesh(results[0]["_sim"], args.baseline_rays)
        baseline["drones"] = results[0]["drones"]
    for r in results:
        r.pop("_sim")
    dev = wp.get_device(args.device)
    device_name = getattr(dev, "name", str(dev))
    print(f"\nliswarm simulator, device {args.device} ({device_name}), "
          f"{results[0]['rays_per_frame'] if results else 0} rays per frame")
    print(f"{'drones':>7} {'mode':>9} {'objects':>8} {'ms/frame':>9} {'p95 ms':>8} {'cpu ms':>7} {'Mrays/s':>8} "
          f"{'points':>7} {'obj pts':>7} {'setup s':>8}")
    for r in results:
        print(f"{r['drones']:>7} {r['mode']:>9} {r['objects']:>8} {r['frame_median_s'] * 1e3:>9.1f} "
              f"{r['frame_p95_s'] * 1e3:>8.1f} {r['frame_cpu_median_s'] * 1e3:>7.1f} {r['rays_per_s'] / 1e6:>8.2f} "
              f"{r['points_per_frame']:>7.0f} "
              f"{r['object_points_per_frame']:>7.0f} {r['setup_s']:>8.1f}")
    if baseline:
        warp_rps = results[0]["rays_per_s"]
        print(f"baseline, same rays and scene ({baseline['drones']} drones, {baseline['triangles']} triangles posed "
              f"at the frame start, build {baseline['scene_build_s']:.2f} s not counted); Warp whole frame "
              f"{warp_rps:.0f} rays/s")
        for name in ("embree", "ray_triangle"):
            if name in baseline:
                b = baseline[name]
                print(f"  trimesh {name:<12} {b['rays']:>6} rays  {b['rays_per_s']:>10.0f} rays/s  "
                      f"Warp/baseline {warp_rps / b['rays_per_s']:>8.1f}x  hit agreement {b['agreement']:.3f}")
    if args.json:
        from pathlib import Path

        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps({
            "device": args.device, "device_name": device_name, "host": platform.node(),
            "python": platform.python_version(), "warp": wp.__version__, "results": results,
            "baseline_trimesh": baseline}, indent=2, default=float))
    return 0


if __name__ == "__main__":
    sys.exit(main())
