"""The command line's progress bars (plumbing): one layout on stderr, and one adapter from
the experiments' progress protocol (``gng``, ``start``, ``advance``) to it."""

from __future__ import annotations

from typing import Any


def progress_bar(*fields: Any) -> Any:
    """A rich ``Progress`` on stderr: description, bar, done of total, ``fields`` (more
    columns), elapsed and remaining time; transient where stderr is not a terminal."""
    from rich.console import Console
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    console = Console(stderr=True)
    return Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        *fields,
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        console=console,
        transient=not console.is_terminal,
    )


class ExperimentBar:
    """What an experiment reports, on a ``progress_bar``: the GNG's exploration steps
    (``gng``), then its episodes (``start``, ``advance``) under ``label``."""

    def __init__(self, bar: Any, label: str) -> None:
        self.bar = bar
        self.label = label
        self.gng_task = None
        self.task = None

    def gng(self, step: int, total: int) -> None:
        if self.gng_task is None:
            self.gng_task = self.bar.add_task("GNG exploration (steps)", total=total)
        self.bar.update(self.gng_task, completed=step)

    def start(self, total: int) -> None:
        self.task = self.bar.add_task(f"{self.label} (episodes)", total=total)

    def advance(self, n: int) -> None:
        if self.task is not None:
            self.bar.update(self.task, advance=n)
