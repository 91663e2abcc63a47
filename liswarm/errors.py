"""The one error type for input a user can get wrong."""

__all__ = ["InputError"]


class InputError(ValueError):
    """Bad user input: a file, field, value or option. The message is one line naming it.

    The CLI prints it without a traceback and exits with status 2.
    """
