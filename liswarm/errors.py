"""The error types a user meets: bad input, and a run stopped by Ctrl-C."""

__all__ = ["InputError", "Interrupted"]


class InputError(ValueError):
    """Bad user input: a file, field, value or option. The message is one line naming it.

    The CLI prints it without a traceback and exits with status 2.
    """


class Interrupted(KeyboardInterrupt):
    """A run stopped by Ctrl-C after ``frames`` frames, its output folder written (rows so far,
    summary.json ``"interrupted": true``). The CLI prints one line and exits with status 130."""

    def __init__(self, frames: int):
        super().__init__(f"interrupted after {frames} frames")
        self.frames = frames
