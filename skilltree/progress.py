"""The one progress bar every long loop shows: description, bar, count, elapsed time, ETA.

`progress_bar(...)` is a context manager yielding a `ProgressHandle`; disabled, it draws nothing
and its methods do nothing, so a loop calls them unconditionally.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TaskID,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)


class ProgressHandle:
    """Advances one bar; `info` is free text shown after the ETA (losses, ACS, ...)."""

    def __init__(self, bar: Progress | None, task: TaskID | None):
        self._bar, self._task = bar, task

    def update(self, *, advance: float | None = None, completed: float | None = None,
               info: str | None = None) -> None:
        if self._bar is None or self._task is None:
            return
        fields = {} if info is None else {"info": info}
        self._bar.update(self._task, advance=advance, completed=completed, **fields)


@contextlib.contextmanager
def progress_bar(description: str, total: float | None, enabled: bool = True,
                 completed: float = 0) -> Iterator[ProgressHandle]:
    """A bar for `total` units starting at `completed` (a resumed loop starts part-way)."""
    if not enabled:
        yield ProgressHandle(None, None)
        return
    bar = Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        TextColumn("eta"),
        TimeRemainingColumn(),
        TextColumn("{task.fields[info]}"),
    )
    with bar:
        task = bar.add_task(description, total=total, completed=completed, info="")
        yield ProgressHandle(bar, task)
