"""Where frames come from: a recording file, a folder of frames, a `liswarm simulate` recording
(frames plus truth), or a scenario simulated in memory (``sim:drones=500,seconds=10``)."""

from __future__ import annotations

import re
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path


from liswarm.errors import InputError
from liswarm.tables import read_table

__all__ = ["Source", "open_source", "parse_scenario_spec", "scenario_config", "simulation_source", "with_plan"]

_PLAN_MARGIN_S = 1.0  # a simulated show's plan reaches this far past its last frame [s]


@dataclass
class Source:
    """Frames and, for simulated input, what really happened.

    Attributes:
        frames: iterable of `liswarm.Frame`.
        frame_count: number of frames when known (for the progress bar).
        description: one line for summaries.
        truth: per object per frame rows (dict of arrays: frame, time_s, object_id, kind, x, y, z, ...).
        faults: injected fault events (time_s, object_id, kind, x, y, z).
        plan: the show plan (``.positions(t_s)``), when known.
        sensor: the recording's `liswarm.config.SensorConfig` (scan pattern, pose), when known
            (simulated input); `Config.with_sensor` makes it the run's [sensor] section.
        world_frame: the frames' points are in the world (plan) frame already (the simulator casts
            its rays from the sensor's pose): the [sensor] pose describes the sensor (its field of
            view) but is not applied to the points again.
        live: frames arrive as they happen, with no end known (a sensor stream): a run writes its
            outputs in place as it goes (`liswarm.outputs.run_pipeline`).
        receiver: the live receiver (`liswarm.live.receiver.UdpReceiver`) of a udp:// input: its
            `LiveStats` go into summary.json and the run closes it at its end.
    """

    frames: Iterable
    frame_count: int | None
    description: str
    truth: dict | None = None
    faults: list | None = None
    plan: object | None = None
    sensor: object | None = None
    live: bool = False
    world_frame: bool = False
    receiver: object | None = None


def parse_scenario_spec(spec: str) -> dict:
    """``sim:drones=500,birds=10,seconds=5`` → {"drones": 500, ...} (numbers parsed, strings kept)."""
    body = spec.split(":", 1)[1] if ":" in spec else ""
    values: dict = {}
    for item in filter(None, (s.strip() for s in body.split(","))):
        if "=" not in item:
            raise InputError(f"scenario {spec!r}: expected key=value, got {item!r}")
        key, raw = (s.strip() for s in item.split("=", 1))
        try:
            value = int(raw)
        except ValueError:
            try:
                value = float(raw)
            except ValueError:
                value = raw
        values[key] = value
    return values


def scenario_config(option_names: str = "--{}", **values):
    """A `ScenarioConfig` of ``values`` whose error messages name the CLI options
    (``option_names`` formats a field name: "--{}" gives --replicate-to) instead of internal names."""
    from liswarm.sim import ScenarioConfig

    try:
        return ScenarioConfig(**values)
    except InputError as err:
        text = re.sub(r"ScenarioConfig\.(\w+)", lambda m: option_names.format(m.group(1).replace("_", "-")), str(err))
        raise InputError(text) from None


def _simulated(spec: str, *, device) -> Source:
    import dataclasses

    from liswarm.sim import ScenarioConfig, simulate

    values = parse_scenario_spec(spec)
    names = {f.name for f in dataclasses.fields(ScenarioConfig)}
    unknown = sorted(set(values) - names)
    if unknown:
        raise InputError(f"scenario {spec!r}: unknown parameter {unknown[0]!r} (valid: {', '.join(sorted(names))})")
    sim = simulate(scenario_config("sim:{}", **values), device=device)
    return simulation_source(sim, f"simulated scenario {spec}")


def simulation_source(sim, description: str) -> Source:
    """A `liswarm.sim.Simulation` as a source: its frames, truth, injected faults, its sensor and its
    plan as a `liswarm.plans.Plan` (`plan_from_show`, the path a simulate folder's plan.skyc takes)."""
    plan = None
    if sim.plan is not None:
        from liswarm.plans import plan_from_show

        plan = plan_from_show(sim.plan, end_s=sim.frame_count * sim.frame_period_s + _PLAN_MARGIN_S)
    return Source(frames=sim.frames(), frame_count=sim.frame_count, description=description, truth=sim.truth,
                  faults=list(sim.faults), plan=plan, sensor=sim.sensor.config_section(), world_frame=True)


def with_plan(source: Source, plan_path=None, *, no_plan: bool = False) -> Source:
    """``source`` with the plan of ``plan_path`` (any `liswarm.plans.read_plan` input) instead of its
    own, or with none (``no_plan``).

    Raises:
        InputError: both given, or a bad plan file (one line naming the file and drone).
    """
    import dataclasses

    if no_plan and plan_path is not None:
        raise InputError("--plan and --no-plan: give one of them")
    if no_plan:
        return dataclasses.replace(source, plan=None)
    if plan_path is None:
        return source
    from liswarm.plans import read_plan

    return dataclasses.replace(source, plan=read_plan(plan_path))


def _recorded_sensor(folder: Path):
    """A simulate folder's [sensor] section: its sensor.toml, or (older folders) scenario.toml's pose."""
    from liswarm.config import config_from_dict, read_toml

    path = folder / "sensor.toml"
    if path.is_file():
        return config_from_dict(read_toml(path, what="sensor"), source=str(path)).sensor
    from liswarm.sim import ScenarioConfig

    return ScenarioConfig.load(folder / "scenario.toml").sensor.config_section()


def _recording(folder: Path, *, frame_period_s: float, reader) -> Source:
    from liswarm.io import read_frames

    frames_dir = folder / "frames"
    truth = read_table(folder / "truth.csv") if (folder / "truth.csv").is_file() else None
    faults = None
    if (folder / "faults.csv").is_file():
        table = read_table(folder / "faults.csv")
        keys = list(table)
        faults = [{k: table[k][i] for k in keys} for i in range(len(table[keys[0]]) if keys else 0)]
    count = len(list(frames_dir.glob("frame_*.pcd"))) or None  # one file a frame (other formats: unknown)
    return Source(
        frames=read_frames(folder, frame_period_s=frame_period_s, reader=reader),  # its frames only
        frame_count=count,
        description=f"simulated recording {folder}",
        truth=truth,
        faults=faults,
        plan=_recorded_plan(folder),
        sensor=_recorded_sensor(folder),
        world_frame=True,  # the simulator's frames
    )


def _recorded_plan(folder: Path):
    """A simulate folder's plan (its plan.skyc, else plan.npz), or None when it has neither."""
    if not any((folder / name).is_file() for name in ("plan.skyc", "plan.npz")):
        return None
    from liswarm.plans import read_plan

    return read_plan(folder)


def _udp(url: str, *, frame_period_s: float, **live_options) -> Source:
    from liswarm.live import open_udp_source

    receiver = open_udp_source(url, frame_rate=1.0 / frame_period_s, **live_options)
    return Source(frames=receiver.frames, frame_count=None, description=receiver.description, live=True,
                  receiver=receiver)


def open_source(input: str, *, frame_period_s: float = 0.1, reader: str | None = None, device=None,
                **live_options) -> Source:
    """Opens INPUT of `liswarm run`.

    Args:
        input: a path, ``sim:...`` or ``udp://HOST:PORT`` (Livox packets received live).
        live_options: for udp:// input, `liswarm.live.open_udp_source` options (sdk, duration_s, ...).

    Raises:
        InputError: missing path, empty folder, unknown reader or scenario parameter, an address
            that cannot be bound.
    """
    if input.startswith("sim:") or input == "sim":
        return _simulated(input, device=device)
    if input.startswith("udp://"):
        return _udp(input, frame_period_s=frame_period_s, **live_options)
    path = Path(input)
    if not path.exists():
        raise InputError(f"{path}: no such file or folder")
    if path.is_dir() and (path / "scenario.toml").is_file():
        return _recording(path, frame_period_s=frame_period_s, reader=reader)
    from liswarm.io import read_frames

    count = None
    if path.is_dir():
        files = [p for p in path.iterdir() if p.is_file() and not p.name.startswith(".")]
        if not files:
            raise InputError(f"{path}: folder holds no frame files")
        count = len(files)
    return Source(
        frames=read_frames(path, frame_period_s=frame_period_s, reader=reader),
        frame_count=count,
        description=str(path),
    )
