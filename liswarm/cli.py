"""The `liswarm` command line: typer commands, rich progress, one-line errors.

Each area keeps its command in a light module (heavy imports inside the function) so that
`liswarm --help` starts fast: sim/command.py, pipeline_command.py, recognition/command.py.
"""

from __future__ import annotations

import sys

import typer

from liswarm import __version__
from liswarm.errors import InputError

__all__ = ["app", "main"]

app = typer.Typer(
    name="liswarm",
    help="Find, recognise and track every drone of a swarm in LiDAR point clouds.",
    add_completion=False,
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    # plain click help: flags show no value placeholder (rich mode prints "<bool>" beside them)
    # and "[s]" or "[m]" in a help text stays text (rich mode takes them for style tags)
    rich_markup_mode=None,
)


def _version(value: bool):
    if value:
        typer.echo(f"liswarm {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: bool = typer.Option(False, "--version", callback=_version, is_eager=True,
                                 help="Print the version and exit."),
):
    """liswarm: LiDAR drone-swarm detection and tracking on Warp (CUDA or CPU)."""


def _register():
    from liswarm import pipeline_command
    from liswarm.live import command as live_command
    from liswarm.recognition import command as recognition_command
    from liswarm.sim import command as sim_command

    app.command("simulate")(sim_command.simulate)
    app.command("run")(pipeline_command.run)
    app.command("demo")(pipeline_command.demo)
    app.command("replay")(live_command.replay)
    app.command("train")(recognition_command.train)
    app.command("eval-classifier")(recognition_command.eval_classifier)


_register()


def main(argv: list[str] | None = None) -> int:
    """Entry point: returns the exit status (0 ok, 2 bad input or usage, 130 interrupted).

    Usage errors (unknown option, bad value) are printed by the CLI framework itself in
    standalone mode; a liswarm `InputError` is printed here as one line without a traceback.
    """
    try:
        app(args=argv, prog_name="liswarm", standalone_mode=True)
    except SystemExit as exc:
        code = exc.code
        return code if isinstance(code, int) else (0 if code is None else 1)
    except KeyboardInterrupt:
        print("liswarm: interrupted", file=sys.stderr)
        return 130
    except InputError as exc:
        print(f"liswarm: error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
