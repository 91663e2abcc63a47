"""Checks of configuration values: one-line `InputError`s naming ``section.field`` and the value.

Every config dataclass (`liswarm.config`, `liswarm.sim.config`) checks itself in ``__post_init__``
with these, so a bad TOML value, CLI option or keyword fails where it enters, not deep in a stage.
"""

from __future__ import annotations

import math

import numpy as np

from liswarm.errors import InputError

__all__ = ["FieldChecks", "choice", "flag", "number", "numbers"]


def number(where: str, value, *, low=None, high=None, low_open: bool = False, integer: bool = False):
    """``value`` as a finite float (or int with ``integer``) within [low, high] (``low_open``: (low, high])."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise InputError(f"{where}: expected a number, got {value!r}")
    if integer and int(value) != value:
        raise InputError(f"{where}: expected an integer, got {value!r}")
    if not math.isfinite(float(value)):
        raise InputError(f"{where}: must be finite, got {value!r}")
    if low is not None and (value <= low if low_open else value < low):
        raise InputError(f"{where}: must be {'>' if low_open else '>='} {low}, got {value!r}")
    if high is not None and value > high:
        raise InputError(f"{where}: must be <= {high}, got {value!r}")
    return int(value) if integer else float(value)


def numbers(where: str, value, *, length: int | None = None, ascending: bool = False, **bounds) -> tuple:
    """``value`` (a list or tuple) as a tuple of checked numbers (see `number` for ``bounds``).

    Args:
        length: the count required (None: any).
        ascending: each number must exceed the one before.
    """
    if isinstance(value, (str, bytes)) or not isinstance(value, (list, tuple, np.ndarray)):
        raise InputError(f"{where}: expected a list of numbers, got {value!r}")
    if length is not None and len(value) != length:
        raise InputError(f"{where}: expected {length} numbers, got {len(value)} ({list(value)!r})")
    out = tuple(number(f"{where}[{i}]", v, **bounds) for i, v in enumerate(value))
    if ascending and any(b <= a for a, b in zip(out, out[1:])):
        raise InputError(f"{where}: must be ascending, got {list(out)!r}")
    return out


def flag(where: str, value) -> bool:
    """``value`` as a bool (numpy bools too); 0 / 1 and strings are errors."""
    if not isinstance(value, (bool, np.bool_)):
        raise InputError(f"{where}: expected true/false, got {value!r}")
    return bool(value)


def choice(where: str, value, options) -> str:
    """``value`` as one of the names ``options``; the message lists them."""
    if not isinstance(value, str) or value not in options:
        raise InputError(f"{where}: unknown name {value!r} (valid: {', '.join(options)})")
    return value


class FieldChecks:
    """Checks fields of one config dataclass in place: ``FieldChecks(self, "track").number("gate_m", low=0)``.

    Each method reads the field, checks it (naming ``section.field``) and stores the coerced value.
    """

    def __init__(self, obj, section: str):
        self.obj, self.section = obj, section

    def _apply(self, name: str, check, *args, **kwargs):
        value = check(f"{self.section}.{name}", getattr(self.obj, name), *args, **kwargs)
        setattr(self.obj, name, value)
        return value

    def number(self, name: str, **bounds) -> float:
        return self._apply(name, number, **bounds)

    def integer(self, name: str, **bounds) -> int:
        return self._apply(name, number, integer=True, **bounds)

    def numbers(self, name: str, *, one_more_than: str | None = None, **kwargs) -> tuple:
        """A tuple of numbers; ``one_more_than`` names the field of band edges it pairs with (near → far)."""
        if one_more_than is not None:
            value, edges = getattr(self.obj, name), getattr(self.obj, one_more_than)
            if isinstance(value, (list, tuple)) and len(value) != len(edges) + 1:
                self.fail(name, f"needs {len(edges) + 1} values for the {len(edges)} edges of "
                                f"{self.section}.{one_more_than} {list(edges)!r}, got {len(value)} ({list(value)!r})")
        return self._apply(name, numbers, **kwargs)

    def flag(self, name: str) -> bool:
        return self._apply(name, flag)

    def choice(self, name: str, options) -> str:
        return self._apply(name, choice, options)

    def text(self, name: str) -> str:
        value = getattr(self.obj, name)
        if not isinstance(value, str):
            raise InputError(f"{self.section}.{name}: expected a string, got {value!r}")
        return value

    def fail(self, name: str, message: str):
        """Raises the one-line error ``section.name: message``."""
        raise InputError(f"{self.section}.{name}: {message}")
