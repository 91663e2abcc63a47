"""The `liswarm` command line: typer commands, rich progress, one-line errors.

Each area keeps its command in a light module (heavy imports inside the function) so that
`liswarm --help` starts fast: sim/command.py, pipeline_command.py, recognition/command.py.
"""

from __future__ import annotations

import functools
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


class _CtrlC(Exception):
    """Ctrl-C inside a command, carried past the CLI framework (which turns a KeyboardInterrupt into
    a silent exit 130, or "Aborted!" and 1 in older versions) to `main`'s one line."""


def _interruptible(command):
    """``command`` with Ctrl-C anywhere in it (set-up, kernel compiles, the frame loop, the report)
    ending in `_CtrlC`; a run's `liswarm.errors.Interrupted` says how many frames it wrote."""

    @functools.wraps(command)
    def wrapper(*args, **kwargs):
        try:
            return command(*args, **kwargs)
        except KeyboardInterrupt as exc:
            raise _CtrlC(str(exc) or "interrupted") from None

    return wrapper


def _register():
    from liswarm import pipeline_command
    from liswarm.live import command as live_command
    from liswarm.recognition import command as recognition_command
    from liswarm.sim import command as sim_command

    app.command("simulate")(_interruptible(sim_command.simulate))
    app.command("run")(_interruptible(pipeline_command.run))
    app.command("demo")(_interruptible(pipeline_command.demo))
    app.command("replay")(_interruptible(live_command.replay))
    app.command("train")(_interruptible(recognition_command.train))
    app.command("eval-classifier")(_interruptible(recognition_command.eval_classifier))


_register()


def main(argv: list[str] | None = None) -> int:
    """Entry point: returns the exit status (0 ok, 2 bad input or usage, 130 interrupted).

    The CLI framework runs outside its standalone mode so that Ctrl-C anywhere (setting up a
    simulation, compiling kernels, writing the report) ends in the same one line and status 130,
    not click's "Aborted!" and status 1; usage errors (unknown option, bad value) are printed by
    the framework as usual, and a liswarm `InputError` as one line without a traceback.
    """
    try:
        result = app(args=argv, prog_name="liswarm", standalone_mode=False)
    except SystemExit as exc:
        code = exc.code
        return code if isinstance(code, int) else (0 if code is None else 1)
    except _CtrlC as exc:
        print(f"liswarm: {exc}", file=sys.stderr)
        return 130
    except (KeyboardInterrupt, typer.Abort):
        print("liswarm: interrupted", file=sys.stderr)
        return 130
    except InputError as exc:
        print(f"liswarm: error: {exc}", file=sys.stderr)
        return 2
    except Exception as exc:
        # the framework's usage errors (unknown option, bad value, missing argument) print themselves;
        # their class lives in click or, in newer typer, in typer's own copy of it
        if callable(getattr(exc, "show", None)) and isinstance(getattr(exc, "exit_code", None), int):
            exc.show()
            return exc.exit_code
        raise
    return result if isinstance(result, int) else 0


if __name__ == "__main__":
    sys.exit(main())
