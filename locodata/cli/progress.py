"""The one progress bar of the long-running commands (``collect``, ``train``, ``eval``, ``demo``,
``reproduce``)."""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from rich.console import Console
    from rich.progress import Progress


def stage_progress(console: Console, label: str) -> Progress:
    """A rich progress bar: the bold ``label``, the bar, done/total, the task's ``info`` field,
    elapsed and remaining time (kept on screen when it stops).

    Example:
        >>> bar = stage_progress(console, "train")                      # doctest: +SKIP
        >>> task = bar.add_task("train", total=100, info="")            # doctest: +SKIP
        >>> with bar:                                                   # doctest: +SKIP
        ...     bar.update(task, completed=10, info="loss +0.1234")
    """
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    return Progress(TextColumn(f"[bold]{label}[/]"), BarColumn(), MofNCompleteColumn(),
                    TextColumn("{task.fields[info]}"), TimeElapsedColumn(), TimeRemainingColumn(),
                    console=console, transient=False)
