"""Rich progress bars for long loops, a line per phase between them, and nothing when output is not wanted."""

from __future__ import annotations

import time
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from typing import TypeVar

__all__ = ["phase", "progress"]

T = TypeVar("T")


def progress(items: Iterable[T], *, total: int | None = None, description: str = "",
             enabled: bool = True) -> Iterator[T]:
    """Yields ``items`` while drawing a rich progress bar on stderr (no bar when disabled)."""
    if not enabled:
        yield from items
        return
    from rich.console import Console
    from rich.progress import (BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn,
                               TimeRemainingColumn)

    columns = (
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        TextColumn("eta"),
        TimeRemainingColumn(),
    )
    with Progress(*columns, console=Console(stderr=True), transient=False) as bar:
        task = bar.add_task(description, total=total)
        for item in items:
            yield item
            bar.advance(task)


@contextmanager
def phase(description: str, *, enabled: bool = True):
    """A spinner on stderr while the block runs, then one line with its duration, so a long step
    outside a progress bar (simulation set-up, kernel compiles, metrics, the report) is not silent."""
    if not enabled:
        yield
        return
    from rich.console import Console

    console = Console(stderr=True)
    t0 = time.perf_counter()
    with console.status(f"{description} …"):
        yield
    console.print(f"[dim]{description}: {time.perf_counter() - t0:.1f} s[/dim]", highlight=False)
