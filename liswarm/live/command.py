"""`liswarm replay` (typer command), and the live parts of `liswarm run` (options, levelling, observers).

Kept apart from `liswarm.pipeline_command` so that the run command only names them: the checks
of the live options, the IMU levelling of a live source given no [sensor] pose, and the
observers of the frame loop (status line, alerts).
"""

from __future__ import annotations

import itertools
from pathlib import Path
from typing import Optional

import typer

from liswarm.errors import InputError

__all__ = ["check_output_options", "level_live_source", "live_options", "replay", "run_observers"]


def _check_sdk(sdk: int | None) -> None:
    if sdk is not None and sdk not in (1, 2):
        raise InputError(f"--sdk: must be 1 or 2, got {sdk}")


def live_options(input: str, *, sdk: int | None, duration_s: float | None) -> dict:
    """`open_source` options of a udp:// INPUT; ``--sdk`` and ``--duration`` are refused for other inputs."""
    if not input.startswith("udp://"):
        for name, value in (("--sdk", sdk), ("--duration", duration_s)):
            if value is not None:
                raise InputError(f"{name}: only for udp:// input, got {input!r}")
        return {}
    _check_sdk(sdk)
    if duration_s is not None and not duration_s > 0:
        raise InputError(f"--duration: must be > 0, got {duration_s}")
    return {"sdk": sdk, "duration_s": duration_s}


def check_output_options(*, track_rows: str, parquet_rotate_s: float | None) -> None:
    """``--track-rows`` and ``--parquet-rotate-s``, checked before any work starts."""
    from liswarm.row_filter import TRACK_ROW_MODES

    if track_rows not in TRACK_ROW_MODES:
        raise InputError(f"--track-rows: unknown mode {track_rows!r} (valid: {', '.join(TRACK_ROW_MODES)})")
    if parquet_rotate_s is not None:
        if not (parquet_rotate_s > 0 and parquet_rotate_s < float("inf")):
            raise InputError(f"--parquet-rotate-s: must be a positive number of seconds, got {parquet_rotate_s}")
        from liswarm.io._common import optional_import

        optional_import("pyarrow", "Parquet")


def level_live_source(source, config, *, show: bool = True):
    """(source, config) with [sensor] pitch and roll from the sensor's gravity vector.

    Only for a live source whose config has no [sensor] pose: it waits for the first frame (so
    that IMU packets have arrived), then levels by `LiveStats.accel_g` when the sensor sends
    one. The frame is put back in front of the others.
    """
    from liswarm.config import SensorConfig
    from liswarm.live.session import sensor_from_gravity

    if source.receiver is None or config.sensor != SensorConfig():
        return source, config
    frames = iter(source.frames)
    first = next(frames, None)
    source.frames = frames if first is None else itertools.chain([first], frames)
    accel = source.receiver.stats.accel_g
    if accel is None:
        return source, config
    config = config.with_sensor(sensor_from_gravity(config.sensor, accel))
    if show:
        typer.echo(f"levelled by the IMU's gravity vector: pitch {config.sensor.pitch_deg:.2f}°, "
                   f"roll {config.sensor.roll_deg:.2f}°", err=True)
    return source, config


def run_observers(source, config, *, alerts: str | None, quiet: bool) -> list:
    """The frame loop's observers: the status line of a live run, the alerts of ``--alerts``."""
    from liswarm.live.session import RunAlerts, StatusLine

    observers = []
    if source.live and not quiet:
        observers.append(StatusLine(source.receiver))
    if alerts is not None:
        observers.append(RunAlerts(alerts, config.alerts))
    return observers


def replay(
    file: Path = typer.Argument(..., metavar="FILE", help="Any recording liswarm reads (LVX2, PCD folder, ...)."),
    to: str = typer.Option(..., "--to", help="Where to send the packets: udp://HOST:PORT."),
    sdk: int = typer.Option(1, "--sdk", help="Packet protocol: 1 (Livox SDK1) or 2 (Livox SDK2)."),
    rate: float = typer.Option(1.0, "--rate", help="Pace: 1 = as recorded, 2 = twice as fast, 0 = at once."),
    frame_rate: float = typer.Option(10.0, "--frame-rate", help="Frames per second for folders of frames [Hz]."),
    reader: Optional[str] = typer.Option(None, "--reader", help="Force a reader by name (default: by suffix)."),
):
    """Play a recording as Livox point packets to udp://HOST:PORT (demos, tests, soak runs)."""
    from liswarm.live.replay import parse_udp_url
    from liswarm.live.replay import replay as send

    _check_sdk(sdk)
    if not (rate >= 0 and rate < float("inf")):
        raise InputError(f"--rate: must be a finite number >= 0, got {rate}")
    if not frame_rate > 0:
        raise InputError(f"--frame-rate: must be > 0, got {frame_rate}")
    parse_udp_url(to)
    if not file.exists():
        raise InputError(f"{file}: no such file or folder")
    kwargs = {"frame_period_s": 1.0 / frame_rate} | ({"reader": reader} if reader is not None else {})
    stats = send(file, to, sdk=sdk, rate=rate, **kwargs)
    if stats.frames == 0:
        raise InputError(f"{file}: no frames to replay")
    typer.echo(f"sent {stats.packets} packets ({stats.points:,} points, {stats.frames} frames) to {to} "
               f"in {stats.seconds:.2f} s")
