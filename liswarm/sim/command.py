"""`liswarm simulate`: write a simulated drone-show recording with its ground truth.

Light module: heavy imports happen inside the command (liswarm/cli.py imports this at start).
"""

from __future__ import annotations

from pathlib import Path

import typer

from liswarm.errors import InputError

__all__ = ["parse_faults", "simulate"]


def parse_faults(text: str) -> dict[str, int]:
    """"fall,drift" / "fall=2,freeze=1" / "none" -> counts per kind (InputError on bad text)."""
    text = text.strip()
    if text.lower() in ("", "none", "0"):
        return {}
    counts: dict[str, int] = {}
    for part in text.split(","):
        name, _, num = part.strip().partition("=")
        try:
            count = int(num) if num else 1
        except ValueError:
            raise InputError(f"--faults: bad count {num!r} in {part!r} (use e.g. fall=2,drift=1)") from None
        counts[name.strip()] = counts.get(name.strip(), 0) + count
    return counts


def simulate(
    out: Path = typer.Option(..., "--out", "-o", help="Folder to write the recording to (created)."),
    drones: int = typer.Option(500, "--drones", help="Drones in the show (0: birds and clutter only)."),
    birds: int = typer.Option(10, "--birds", help="Birds, in flocks crossing the view."),
    seconds: float = typer.Option(10.0, "--seconds", help="Length of the recording [s]."),
    seed: int = typer.Option(0, "--seed", help="Random seed; the same seed gives the same output."),
    device: str = typer.Option(None, "--device", help="Warp device for the ray casting: cpu or cuda:N."),
    fmt: str = typer.Option("pcd", "--format", help="Frame format: pcd, las, laz, lvx2 or ros2."),
    png: bool = typer.Option(False, "--png", help="Also save frame.png: one frame in three planes, by class."),
    png_frames: int = typer.Option(1, "--png-frames", help="Frames stacked in the PNG [frames] (10 = one second)."),
    faults: str = typer.Option("fall,drift,freeze,propeller", "--faults",
                               help="Faults to inject: kinds with counts, e.g. fall=2,drift=1, or none."),
    formations: str = typer.Option("grid,sphere,ring,helix,letters", "--formations",
                                   help="Formations flown in order (grid, sphere, ring, helix, letters)."),
    replicate_to: int = typer.Option(None, "--replicate-to",
                                     help="Paper's replication mode: copy the show (1.85 m apart) up to N "
                                          "drones [drones]."),
    sensor: str = typer.Option("rosette18", "--sensor", help="Sensor model: rosette18, avia, tele15 or mid360."),
    clutter: bool = typer.Option(True, "--clutter/--no-clutter", help="Ground relief, trees, buildings, poles."),
    scenario: Path = typer.Option(None, "--scenario",
                                  help="Repeat a recorded scenario (its scenario.toml); the other scenario "
                                       "options are ignored."),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress bar."),
):
    """Simulate a drone show seen by a rosette LiDAR; write frames, truth, plan and scenario."""
    from liswarm.output_folder import check_output_folder
    from liswarm.sim import ScenarioConfig, write_recording
    from liswarm.sim.scan_patterns import sensor_for
    from liswarm.sim import simulate as run_simulation
    from liswarm.sim.recording import FORMATS
    from liswarm.sources import scenario_config

    if png_frames < 1:
        raise InputError(f"--png-frames: must be >= 1, got {png_frames}")
    if fmt not in FORMATS:
        raise InputError(f"--format: unknown frame format {fmt!r} (valid: {', '.join(FORMATS)})")
    check_output_folder(out, outputs=False)
    if scenario is not None:
        config = ScenarioConfig.load(scenario)
    else:
        config = scenario_config(
            drones=drones, birds=birds, seconds=seconds, seed=seed, faults=parse_faults(faults),
            formations=tuple(f.strip() for f in formations.split(",") if f.strip()),
            replicate_to=replicate_to, clutter=clutter, sensor=sensor_for(sensor),
        )
    sim = run_simulation(config, device=device)
    write_recording(sim, out, fmt=fmt, progress=not quiet)
    if png:
        from liswarm.report.planes import save_planes

        start = max(0, min(sim.frame_count // 2, sim.frame_count - png_frames))
        frames = list(sim.frames(start=start, stop=start + png_frames))
        save_planes(frames, Path(out) / "frame.png", kinds=sim.objects["kind"])
    if not quiet:
        truth = sim.truth
        typer.echo(f"wrote {sim.frame_count} frames, {int(truth['points'].sum())} object points, "
                   f"{len(sim.faults)} faults to {out}", err=True)
