"""A simulation on disk: frames in a standard format plus the truth tables and the scenario.

Layout of ``out_dir``::

    frames/frame_000000.pcd ...   (fmt="pcd": x y z intensity t; other formats via liswarm.io)
    point_labels.npz              per-point object id of every frame (key frame_000000, ...; -1 background)
    truth.csv                     per object per frame: frame,time_s,object_id,kind,x,y,z,vx,vy,vz,in_fov,points
    objects.csv                   object_id,kind,species,span_m,reflectivity
    faults.csv                    time_s,object_id,kind,x,y,z,detail
    plan.npz                      times_s [frames], positions [frames, drones, 3] float32, drone_ids, formations
    plan.skyc                     the same plan as a Skybrush show (liswarm.plans.read_plan; within 1 mm)
    scenario.toml                 the effective scenario and sensor config
    sensor.toml                   the pipeline config's [sensor] section: scan pattern and pose (`--config` takes it)
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from liswarm.errors import InputError
from liswarm.tables import INJECTED_FAULT_COLUMNS, OBJECT_COLUMNS, write_table

__all__ = ["FORMATS", "write_recording"]

FORMATS = ("pcd", "las", "laz", "lvx2", "ros2")


def write_recording(sim, out_dir, *, fmt: str = "pcd", progress: bool = False) -> Path:
    """Renders every frame of ``sim`` and writes the recording (see the module docstring).

    Args:
        sim: a Simulation.
        out_dir: folder to write (created).
        fmt: frame format: "pcd" (a folder of PCD files), "las", "laz", "lvx2" or "ros2".
        progress: draw a progress bar on stderr.

    Returns:
        ``out_dir`` as a Path.
    """
    from liswarm.io import write_frames
    from liswarm.progress import progress as bar

    if fmt not in FORMATS:
        raise InputError(f"recording format: unknown format {fmt!r} (valid: {', '.join(FORMATS)})")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    labels: dict[str, np.ndarray] = {}

    def frames():
        for frame in bar(sim.frames(), total=sim.frame_count, description="simulate", enabled=progress):
            labels[f"frame_{frame.index:06d}"] = frame.truth
            yield frame

    target = out / "frames" if fmt in ("pcd", "ros2") else out
    write_frames(frames(), target, fmt=fmt, frame_period_s=sim.frame_period_s)
    np.savez_compressed(out / "point_labels.npz", **labels)
    write_table(sim.truth, out / "truth.csv", decimals=4)
    write_table({k: sim.objects[k] for k in OBJECT_COLUMNS}, out / "objects.csv", decimals=4)
    write_table({k: [getattr(f, k) for f in sim.faults] for k in INJECTED_FAULT_COLUMNS}, out / "faults.csv",
                decimals=4)
    if sim.plan is not None:
        times = np.arange(sim.frame_count) * sim.frame_period_s
        np.savez_compressed(out / "plan.npz", times_s=times, drone_ids=sim.plan.drone_ids,
                            positions=np.stack([sim.plan.positions(t) for t in times]).astype(np.float32),
                            formations=np.array(sim.plan.formations))
        from liswarm.plans import plan_from_show, write_skyc

        write_skyc(plan_from_show(sim.plan, end_s=sim.frame_count * sim.frame_period_s), out / "plan.skyc")
    from liswarm.config import write_config

    scenario = dataclasses.asdict(sim.config) if sim.config is not None else {"sensor": dataclasses.asdict(sim.sensor)}
    write_config({"scenario": scenario, "format": fmt}, out, "scenario.toml")
    write_config({"sensor": dataclasses.asdict(sim.sensor.config_section())}, out, "sensor.toml")
    return out
