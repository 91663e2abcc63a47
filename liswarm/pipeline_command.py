"""`liswarm run` and `liswarm demo` (typer commands; heavy imports stay inside)."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from liswarm.errors import InputError

__all__ = ["demo", "run"]


INPUT_HELP = ("Recording file, folder of frames (*.pcd …), a `liswarm simulate` folder, or a scenario to "
              "simulate: sim:drones=500,seconds=10")
OUT_HELP = "Output folder (created; the outputs of an earlier run in it are replaced)."
NO_PLAN_HELP = "Track without the show plan, even where the input has one (plan-free fault detection)."
DEVICE_HELP = "cpu or cuda:0 (default: Warp's default device)."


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


def _interrupted(exc) -> typer.Exit:
    typer.echo(f"liswarm: {exc}", err=True)
    return typer.Exit(130)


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
    no_plan: bool = typer.Option(False, "--no-plan", help=NO_PLAN_HELP),
):
    """Detect, recognise and track every drone of INPUT; write CSVs, summary.json and a report."""
    from liswarm.config import load_config
    from liswarm.device import resolve_device
    from liswarm.errors import Interrupted
    from liswarm.output_folder import check_output_folder
    from liswarm.outputs import run_pipeline
    from liswarm.progress import phase
    from liswarm.sources import open_source

    _check_positive("--frame-rate", frame_rate)
    if max_frames is not None and max_frames < 1:
        raise InputError(f"--max-frames: must be >= 1, got {max_frames}")
    _check_reader(reader)
    check_output_folder(out)
    cfg = load_config(config)
    dev = resolve_device(device)
    with phase(f"opening {input}", enabled=not quiet):
        source = open_source(input, frame_period_s=1.0 / frame_rate, reader=reader, device=dev)
    cfg = cfg.with_sensor(source.sensor)  # a simulate folder's pose fills in an unset [sensor]
    if no_plan:
        source.plan = None
    try:
        summary = run_pipeline(source, out, config=cfg, device=dev, show_progress=not quiet, report=not no_report,
                               max_frames=max_frames, rerun_path=rerun)
    except Interrupted as exc:
        raise _interrupted(exc) from None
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
    from liswarm.errors import Interrupted
    from liswarm.output_folder import check_output_folder
    from liswarm.outputs import run_pipeline
    from liswarm.progress import phase
    from liswarm.sources import Source

    _check_positive("--seconds", seconds)
    check_output_folder(out)
    from liswarm.sources import scenario_config

    scenario = scenario_config(drones=drones, birds=birds, seconds=seconds, seed=seed,
                               **({} if faults else {"faults": {}}))
    dev = resolve_device(device)
    from liswarm.sim import simulate

    with phase("setting up the show (plan, meshes, sensor)"):
        sim = simulate(scenario, device=dev)
    source = Source(
        frames=sim.frames(), frame_count=sim.frame_count,
        description=f"demo show: {drones} drones, {birds} birds, {seconds:g} s, seed {seed}",
        truth=sim.truth, faults=list(sim.faults), plan=None if no_plan else sim.plan,
        sensor=sim.sensor.config_section(),
    )
    # the show preset: sparse returns, formations, long holds (liswarm/presets/show.toml)
    try:
        summary = run_pipeline(source, out, config=load_config("show").with_sensor(source.sensor), device=dev,
                               rerun_path=rerun)
    except Interrupted as exc:
        raise _interrupted(exc) from None
    print_summary(summary, out)


def _metric_table(summary: dict):
    """Exported, live (measured rows) and the oracle ceiling of the same run, side by side."""
    from rich.table import Table

    columns = [("exported", summary.get("metrics")), ("live (measured rows)", summary.get("metrics_live")),
               ("oracle ceiling", summary.get("metrics_oracle"))]
    columns = [(name, m) for name, m in columns if m]
    table = Table(title="tracking vs truth (oracle: truth association of this run's detections)")
    table.add_column("metric")
    for name, _ in columns:
        table.add_column(name, justify="right")
    for key, fmt in (("mota", "{:.3f}"), ("idf1", "{:.3f}"), ("hota", "{:.3f}"), ("precision", "{:.3f}"),
                     ("recall", "{:.3f}"), ("id_switches", "{}"), ("hyp_ids", "{}"), ("motp", "{:.3f}")):
        table.add_row(key if key != "hyp_ids" else "track ids",
                      *(fmt.format(m[key]) if m.get(key) is not None else "-" for _, m in columns))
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
        table.add_row("faults found / injected", f"{match.get('matched', 0)} matched of {match.get('injected', 0)} "
                                                 f"injected ({summary['faults']} reported)")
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
