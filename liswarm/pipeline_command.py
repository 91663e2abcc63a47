"""`liswarm run` and `liswarm demo` (typer commands; heavy imports stay inside)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Optional

import typer

from liswarm.errors import InputError

__all__ = ["demo", "run"]


INPUT_HELP = ("Recording file, folder of frames (*.pcd …), a `liswarm simulate` folder, a scenario to "
              "simulate (sim:drones=500,seconds=10), or udp://HOST:PORT (Livox packets, live)")
OUT_HELP = "Output folder (created; the outputs of an earlier run in it are replaced)."
DEVICE_HELP = "cpu or cuda:0 (default: Warp's default device)."
LIVE_HELP = {
    "alerts": "Write JSON-line alerts (track confirmed, zone entry/exit, fault) to PATH or udp://HOST:PORT.",
    "track_rows": "tracks rows: every (each reported track each frame) or changed (when measured or changed).",
    "parquet": "Write detections and tracks as Parquet parts of this many seconds each, not CSV [s].",
    "connect": "A live Rerun view: connect to a running viewer at ADDR (viz extra).",
}


def _check_positive(name: str, value: float) -> None:
    if not value > 0:
        raise InputError(f"{name}: must be > 0, got {value}")


def _check_reader(reader: str | None) -> None:
    if reader is None:
        return
    from liswarm.io import reader_names

    names = reader_names()
    if reader not in names:
        raise InputError(f"--reader: unknown reader {reader!r} (valid: {', '.join(names)})")


def _reader_help() -> str:
    from liswarm.io import reader_names

    return f"Force a reader by name: {', '.join(reader_names())} (default: by suffix)."


PLAN_HELP = ("Show plan: a Skybrush .skyc, a Skybrush zipped CSV, a drone,time_s,x,y,z CSV, a plan.npz or a "
             "`liswarm simulate` folder (default: a simulate folder's or a simulated scenario's own plan).")
NO_PLAN_HELP = "Run without a plan (faults from the tracks' motion; no plan_drone, no drones.csv)."
POSE_HELP = ("Sensor pose in the plan frame, x,y,z,yaw,pitch,roll [m, deg] (boresight +x; R = yaw·pitch·roll): "
             "points are levelled into that frame before preprocessing. Overrides [sensor] of --config.")
CLOCK_HELP = "Plan time minus recording time [s] (overrides [sensor] clock_offset_s)."
FIT_POSE_HELP = ("Fit the sensor pose and clock offset to the plan on the first seconds' detections (from the given "
                 "pose, roughly right) and run with the fit; refuses when the residual stays large.")


def parse_sensor_pose(text: str) -> tuple[float, ...]:
    """``"x,y,z,yaw,pitch,roll"`` → six finite floats [m, deg] (InputError naming --sensor-pose)."""
    import math

    parts = [p.strip() for p in text.split(",")]
    if len(parts) != 6:
        raise InputError(f"--sensor-pose: expected x,y,z,yaw,pitch,roll (6 numbers), got {text!r}")
    try:
        values = tuple(float(p) for p in parts)
    except ValueError:
        raise InputError(f"--sensor-pose: not a number in {text!r}") from None
    if not all(math.isfinite(v) for v in values):
        raise InputError(f"--sensor-pose: values must be finite, got {text!r}")
    return values


def sensor_options(cfg, sensor_pose: str | None, clock_offset: float | None):
    """``cfg`` with the [sensor] pose and clock offset of the command line."""
    import dataclasses
    import math

    sensor = cfg.sensor
    if sensor_pose is not None:
        x, y, z, yaw, pitch, roll = parse_sensor_pose(sensor_pose)
        sensor = dataclasses.replace(sensor, position=(x, y, z), yaw_deg=yaw, pitch_deg=pitch, roll_deg=roll)
    if clock_offset is not None:
        if not math.isfinite(clock_offset):
            raise InputError(f"--clock-offset: must be finite, got {clock_offset}")
        sensor = dataclasses.replace(sensor, clock_offset_s=float(clock_offset))
    return dataclasses.replace(cfg, sensor=sensor)


def run(
    input: str = typer.Argument(..., metavar="INPUT", help=INPUT_HELP),
    out: Path = typer.Option(..., "--out", help=OUT_HELP),
    device: Optional[str] = typer.Option(None, "--device", help=DEVICE_HELP),
    config: Optional[Path] = typer.Option(None, "--config",
                                          help="TOML file overriding the defaults, or a preset name (show)."),
    frame_rate: float = typer.Option(10.0, "--frame-rate", help="Frames per second for folders of frames [Hz]."),
    reader: Optional[str] = typer.Option(None, "--reader", help=_reader_help()),
    max_frames: Optional[int] = typer.Option(None, "--max-frames", help="Stop after this many frames [frames]."),
    no_report: bool = typer.Option(False, "--no-report", help="Skip the PNG/HTML report."),
    quiet: bool = typer.Option(False, "--quiet", help="No progress bar, phase lines or table."),
    rerun: Optional[Path] = typer.Option(None, "--rerun", help="Also write a rerun .rrd recording (viz extra)."),
    plan: Optional[Path] = typer.Option(None, "--plan", help=PLAN_HELP),
    no_plan: bool = typer.Option(False, "--no-plan", help=NO_PLAN_HELP),
    sensor_pose: Optional[str] = typer.Option(None, "--sensor-pose", help=POSE_HELP),
    clock_offset: Optional[float] = typer.Option(None, "--clock-offset", help=CLOCK_HELP),
    fit_pose: bool = typer.Option(False, "--fit-pose", help=FIT_POSE_HELP),
    sdk: Optional[int] = typer.Option(None, "--sdk", help="udp:// input: Livox SDK 1 or 2 (default: by header)."),
    duration: Optional[float] = typer.Option(None, "--duration", help="udp:// input: stop after this long [s]."),
    alerts: Optional[str] = typer.Option(None, "--alerts", help=LIVE_HELP["alerts"]),
    track_rows: str = typer.Option("every", "--track-rows", help=LIVE_HELP["track_rows"]),
    parquet_rotate_s: Optional[float] = typer.Option(None, "--parquet-rotate-s", help=LIVE_HELP["parquet"]),
    rerun_connect: Optional[str] = typer.Option(None, "--rerun-connect", help=LIVE_HELP["connect"]),
    rerun_spawn: bool = typer.Option(False, "--rerun-spawn", help="A live Rerun view in a new viewer (viz extra)."),
):
    """Detect, recognise and track every drone of INPUT; write CSVs, summary.json and a report."""
    from liswarm.config import load_config
    from liswarm.device import resolve_device
    from liswarm.live.command import check_output_options, level_live_source, live_options, run_observers
    from liswarm.output_folder import check_output_folder
    from liswarm.outputs import run_pipeline
    from liswarm.progress import phase
    from liswarm.sources import open_source, with_plan

    _check_positive("--frame-rate", frame_rate)
    live = live_options(input, sdk=sdk, duration_s=duration)
    check_output_options(track_rows=track_rows, parquet_rotate_s=parquet_rotate_s)
    from liswarm.report.viewer import check_viewer

    check_viewer(rerun, connect=rerun_connect, spawn=rerun_spawn)
    if max_frames is not None and max_frames < 1:
        raise InputError(f"--max-frames: must be >= 1, got {max_frames}")
    _check_reader(reader)
    if no_plan and (plan is not None or fit_pose):
        raise InputError(f"{'--plan' if plan is not None else '--fit-pose'} and --no-plan: give one of them")
    check_output_folder(out)
    cfg = sensor_options(load_config(config), sensor_pose, clock_offset)
    dev = resolve_device(device)
    with phase(f"opening {input}", enabled=not quiet):
        source = with_plan(open_source(input, frame_period_s=1.0 / frame_rate, reader=reader, device=dev, **live),
                           plan, no_plan=no_plan)
    if source.world_frame and (sensor_pose is not None or fit_pose):
        raise InputError(f"{'--sensor-pose' if sensor_pose is not None else '--fit-pose'}: the frames of "
                         f"{source.description} are in the plan frame already (the pose levels sensor-frame "
                         f"recordings)")
    cfg = cfg.with_sensor(source.sensor)  # a simulate folder's pose fills in an unset [sensor]
    if fit_pose:
        from liswarm.pose_fit import fit_run_pose

        with phase("fitting the sensor pose to the plan", enabled=not quiet):
            cfg = fit_run_pose(source, cfg, device=dev, echo=not quiet)
        source = with_plan(open_source(input, frame_period_s=1.0 / frame_rate, reader=reader, device=dev), plan)
    source, cfg = level_live_source(source, cfg, show=not quiet)  # a live sensor's gravity vector
    # Ctrl-C: run_pipeline writes the folder, then raises Interrupted; liswarm.cli prints its line
    summary = run_pipeline(source, out, config=cfg, device=dev, show_progress=not quiet, report=not no_report,
                           max_frames=max_frames, rerun_path=rerun, rerun_connect=rerun_connect,
                           rerun_spawn=rerun_spawn, track_rows=track_rows, parquet_rotate_s=parquet_rotate_s,
                           observers=run_observers(source, cfg, alerts=alerts, quiet=quiet))
    if not quiet:
        print_summary(summary, out)


def demo(
    drones: int = typer.Option(500, "--drones", help="Drones in the simulated show (0: birds and clutter only)."),
    seconds: float = typer.Option(30.0, "--seconds", help="Show length [s]."),
    birds: int = typer.Option(12, "--birds", help="Birds crossing the view."),
    faults: bool = typer.Option(True, "--faults/--no-faults",
                                help="Inject drone faults (fall, drift, freeze, propeller)."),
    seed: int = typer.Option(7, "--seed", help="Random seed of the show; the same seed gives the same outputs."),
    out: Path = typer.Option(Path("liswarm-demo"), "--out", help=OUT_HELP),
    device: Optional[str] = typer.Option(None, "--device", help=DEVICE_HELP),
    rerun: Optional[Path] = typer.Option(None, "--rerun", help="Also write a rerun .rrd recording (viz extra)."),
    no_plan: bool = typer.Option(False, "--no-plan", help=NO_PLAN_HELP),
):
    """Simulate a drone light show (formations, birds, faults), track it and report."""
    from liswarm.config import load_config
    from liswarm.device import resolve_device
    from liswarm.output_folder import check_output_folder
    from liswarm.outputs import run_pipeline
    from liswarm.progress import phase
    from liswarm.sources import simulation_source, with_plan

    _check_positive("--seconds", seconds)
    check_output_folder(out)
    from liswarm.sources import scenario_config

    scenario = scenario_config(drones=drones, birds=birds, seconds=seconds, seed=seed,
                               **({"faults": _demo_faults(drones)} if faults else {"faults": {}}))
    dev = resolve_device(device)
    from liswarm.sim import simulate

    with phase("setting up the show (plan, meshes, sensor)"):
        sim = simulate(scenario, device=dev)
        # the plan as `liswarm run` reads a simulate folder's plan.skyc: a liswarm.plans.Plan
        source = with_plan(simulation_source(sim, f"demo show: {drones} drones, {birds} birds, {seconds:g} s, "
                                                  f"seed {seed}"), no_plan=no_plan)
    # the show preset: sparse returns, formations, long holds (liswarm/presets/show.toml)
    summary = run_pipeline(source, out, config=load_config("show").with_sensor(source.sensor), device=dev,
                           rerun_path=rerun)
    print_summary(summary, out)


def _demo_faults(drones: int) -> dict:
    """The simulator's default faults (one of each kind), as many kinds as a small show has drones."""
    from liswarm.sim import ScenarioConfig

    default = ScenarioConfig.__dataclass_fields__["faults"].default_factory()
    return dict(list(default.items())[:max(drones, 0)])


def _finite(value) -> bool:
    return value is not None and (not isinstance(value, float) or math.isfinite(value))


def _metric_table(summary: dict):
    """Exported, live (measured rows) and the oracle ceiling of the same run, side by side."""
    from rich.table import Table

    columns = [("exported", summary.get("metrics")), ("live (measured rows)", summary.get("metrics_live")),
               ("oracle ceiling", summary.get("metrics_oracle"))]
    columns = [(name, m) for name, m in columns if m]
    # the oracle fills gaps on straight lines as the plan-free tracker does: with a plan, the plan-aided
    # tracker fills them along the plan and can exceed it
    table = Table(title="tracking vs truth (oracle: this run's detections associated by the truth, "
                        "gaps filled on straight lines)")
    table.add_column("metric")
    for name, _ in columns:
        table.add_column(name, justify="right")
    for key, fmt in (("mota", "{:.3f}"), ("idf1", "{:.3f}"), ("hota", "{:.3f}"), ("precision", "{:.3f}"),
                     ("recall", "{:.3f}"), ("id_switches", "{}"), ("hyp_ids", "{}"), ("motp", "{:.3f}")):
        table.add_row(key if key != "hyp_ids" else "track ids",
                      *(fmt.format(m[key]) if _finite(m.get(key)) else "-" for _, m in columns))
    coverage = summary.get("live_coverage")
    if coverage:
        table.add_row("live coverage (seen <= 1 s ago)", *["" if name != columns[1][0] else
                                                           f"{coverage['coverage']:.3f}" for name, _ in columns])
    return table


def print_summary(summary: dict, out: Path) -> None:
    """A rich table: drones, birds, faults, MOT metrics, stage timings."""
    from rich.console import Console
    from rich.table import Table

    table = Table(title=f"liswarm: {summary['input']}", show_header=False)
    table.add_row("frames / points", f"{summary['frames']} / {summary['points']:,}")
    table.add_row("drones (estimate) / birds", f"{summary['drones']} / {summary['birds']}")
    counts = [summary.get(f"{kind}_tracks", 0) for kind in ("drone", "bird", "clutter")]
    table.add_row("tracks: drone / bird / clutter", " / ".join(map(str, counts)))
    rows = summary.get("track_rows")
    if rows:
        table.add_row("tracks.csv rows: measured / coasted", f"{rows['measured']:,} / {rows['coasted']:,}")
    match = summary.get("fault_match")
    if match:
        from liswarm.outputs import FAULT_WINDOW_S

        late = sorted(d for d in (match.get("reported_s") or []) if d is not None and d > FAULT_WINDOW_S)
        late = [f"{d:.1f}" for d in late]
        table.add_row("faults found / injected",
                      f"{match.get('matched', 0)} within {FAULT_WINDOW_S:g} s + {match.get('late', 0)} late"
                      f"{' (' + ' / '.join(late) + ' s)' if late else ''} of {match.get('injected', 0)} injected; "
                      f"{match.get('false_alarms', 0)} false ({summary['faults']} events)")
    else:
        table.add_row("faults reported", str(summary["faults"]))
    if "metrics" in summary and summary["metrics"] is None:
        table.add_row("MOTA / IDF1 / HOTA", "none (no drone in view)")
    for name, stat in summary["timings"].items():
        table.add_row(f"{name} \\[ms] median / p95", f"{stat['median_ms']:.2f} / {stat['p95_ms']:.2f}")
    table.add_row("device", summary["device"])
    table.add_row("outputs", str(out))
    console = Console()
    console.print(table)
    if summary.get("metrics"):
        console.print(_metric_table(summary))
