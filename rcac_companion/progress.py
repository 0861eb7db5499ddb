"""Progress on stderr for long work (a bar, or a spinner for work of unknown length); silent
when stderr is not a terminal."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import contextmanager

from rich.console import Console
from rich.progress import BarColumn, Progress, SpinnerColumn, TextColumn, TimeElapsedColumn


@contextmanager
def progress_bar(description: str, enabled: bool = True
                 ) -> Iterator[Callable[..., None]]:
    """Yield ``advance(fraction, note="")``, which moves the bar to ``fraction`` (0..1) of the
    work and shows ``note`` after it (e.g. the best value so far)."""
    console = Console(stderr=True)
    if not (enabled and console.is_terminal):
        yield lambda fraction, note="": None
        return
    with Progress(
        TextColumn("{task.description}"), BarColumn(), TextColumn("{task.percentage:>3.0f}%"),
        TimeElapsedColumn(), TextColumn("{task.fields[note]}"), console=console, transient=True,
    ) as bar:
        task = bar.add_task(description, total=1.0, note="")

        def advance(fraction: float, note: str = "") -> None:
            bar.update(task, completed=fraction, note=note)

        yield advance


@contextmanager
def waiting(description: str, enabled: bool = True) -> Iterator[None]:
    """A spinner and the time elapsed while work of unknown length runs (a compile, a start);
    nothing when stderr is not a terminal, where the caller says when it starts and ends."""
    console = Console(stderr=True)
    if not (enabled and console.is_terminal):
        yield
        return
    with Progress(SpinnerColumn(), TextColumn("{task.description}"), TimeElapsedColumn(),
                  console=console, transient=True) as spinner:
        spinner.add_task(description, total=None)
        yield
