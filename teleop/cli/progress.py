"""Progress of long commands on stderr (``rich``): shown only when stderr is a terminal and the command
was not given ``--quiet``; otherwise every call is a no-op, so a pipe, a log file or a test's captured
stderr never sees a bar.

One :class:`Progress` per command, used as a context manager; ``task(description, total)`` gives a
:class:`Task` whose ``update(done)`` / ``advance(k)`` move its bar (``total`` None: a spinner with the
elapsed time, e.g. numba's first-run compile). The bars are transient: they are gone when the command
prints its result.
"""

from __future__ import annotations

import sys
from typing import IO, Any

__all__ = ["Progress", "Task", "add_quiet_argument", "enabled"]


def enabled(quiet: bool, stream: IO[str] | None = None) -> bool:
    """Whether progress is shown: not ``quiet`` and ``stream`` (stderr) is a terminal."""
    s = sys.stderr if stream is None else stream
    try:
        return not quiet and s.isatty()
    except (AttributeError, ValueError):  # a closed or odd stream
        return False


def add_quiet_argument(p: Any) -> None:
    """``--quiet`` for a command whose only chatter is its progress."""
    p.add_argument("--quiet", action="store_true", help="no progress on stderr (shown only on a terminal anyway)")


class Task:
    """One bar of a :class:`Progress` (a no-op when progress is off)."""

    def __init__(self, progress: Any, task_id: Any) -> None:
        self._p = progress
        self._id = task_id

    def update(self, done: float, description: str | None = None, total: float | None = None) -> None:
        if self._p is not None:
            kw: dict[str, Any] = {"completed": done}
            if description is not None:
                kw["description"] = description
            if total is not None:
                kw["total"] = total
            self._p.update(self._id, **kw)

    def advance(self, k: float = 1.0) -> None:
        if self._p is not None:
            self._p.advance(self._id, k)

    def done(self) -> None:
        """Finish the bar (and hide it)."""
        if self._p is not None:
            self._p.remove_task(self._id)


class Progress:
    """rich's progress display on stderr when :func:`enabled`, else nothing."""

    def __init__(self, quiet: bool = False) -> None:
        self.on = enabled(quiet)
        self._p: Any = None
        if self.on:
            from rich.console import Console
            from rich.progress import BarColumn, MofNCompleteColumn, SpinnerColumn, TextColumn, TimeElapsedColumn
            from rich.progress import Progress as RichProgress

            self._p = RichProgress(
                SpinnerColumn(),
                TextColumn("{task.description}"),
                BarColumn(),
                MofNCompleteColumn(),
                TimeElapsedColumn(),
                console=Console(file=sys.stderr),
                transient=True,
                redirect_stdout=False,  # (rich's default moves what the command prints to stderr)
                redirect_stderr=False,
            )

    def task(self, description: str, total: float | None) -> Task:
        if self._p is None:
            return Task(None, None)
        return Task(self._p, self._p.add_task(description, total=total))

    def __enter__(self) -> Progress:
        if self._p is not None:
            self._p.start()
        return self

    def __exit__(self, *exc: object) -> None:
        if self._p is not None:
            self._p.stop()
