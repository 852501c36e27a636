"""Progress of long work on stderr, the one way every command shows it.

:class:`Steps` counts named steps (a report's sections, a sweep's dwells, a
study's tests).  On a terminal it draws a rich progress bar (rich comes with
typer), redrawn in place and gone when the work ends; when stderr is not a
terminal (a log file, CI, a pipe) it writes one line per finished step,
``LABEL: STEP done (T s)``, as ``fit`` writes one per finished start.
Library functions take ``progress=None`` (no output) or a :class:`Steps`
and call :meth:`Steps.step` around each step or :meth:`Steps.advance` after it.
"""

from __future__ import annotations

import contextlib
import sys
import time
from typing import TextIO

__all__ = ["Steps", "advance", "step"]


class Steps:
    """Progress of ``total`` named steps of the work called ``label``, on ``stream``.

    Parameters
    ----------
    label : str
        What runs (``"report"``, ``"frf sweep"``): the start of every line.
    total : int, optional
        Number of steps, when known (a bar on a terminal; else a spinner).
    stream : file, optional
        Where to write (default ``sys.stderr``; stdout holds results only).
    tty : bool, optional
        Draw on a terminal (default: whether ``stream`` is one).

    Use as a context manager: the terminal display ends with the block, also on
    Ctrl-C or an error.
    """

    def __init__(self, label: str, total: int | None = None, *, stream: TextIO | None = None,
                 tty: bool | None = None):
        self.label = label
        self.total = total
        self.stream = sys.stderr if stream is None else stream
        isatty = getattr(self.stream, "isatty", lambda: False)
        self.tty = bool(isatty()) if tty is None else tty
        self.done = 0
        self._t = time.perf_counter()
        self._rich = None
        self._task = None

    def __enter__(self) -> Steps:
        if self.tty:
            from rich.console import Console
            from rich.progress import (
                BarColumn,
                MofNCompleteColumn,
                Progress,
                SpinnerColumn,
                TextColumn,
                TimeElapsedColumn,
            )

            self._rich = Progress(SpinnerColumn(), TextColumn("{task.description}"), BarColumn(),
                                  MofNCompleteColumn(), TimeElapsedColumn(),
                                  console=Console(file=self.stream, force_terminal=True),
                                  transient=True)
            self._rich.start()
            self._task = self._rich.add_task(self.label, total=self.total)
        return self

    def __exit__(self, *exc) -> None:
        if self._rich is not None:
            self._rich.stop()
            self._rich = None

    def running(self, name: str) -> None:
        """Show that step ``name`` runs now (on a terminal; a log gets the finished line)."""
        _safe_point()
        if self._rich is not None:
            self._rich.update(self._task, description=f"{self.label}: {name}")

    def advance(self, name: str, detail: str = "") -> None:
        """Step ``name`` has finished (``detail`` goes into the log line)."""
        _safe_point()
        self.done += 1
        now = time.perf_counter()
        if self._rich is not None:
            self._rich.update(self._task, advance=1, description=f"{self.label}: {name} done")
        else:
            of = f" ({self.done}/{self.total})" if self.total else ""
            extra = f", {detail}" if detail else ""
            self.stream.write(f"{self.label}: {name} done{of}{extra}, {now - self._t:.1f} s\n")
            self.stream.flush()
        self._t = now

    @contextlib.contextmanager
    def step(self, name: str):
        """Run one step: shown while it runs, counted when it ends (not when it fails)."""
        self.running(name)
        yield
        self.advance(name)


def _safe_point() -> None:
    # between steps: an interrupt swallowed inside one (a weakref callback) is raised here
    from ._io import check_interrupt

    check_interrupt()


def step(progress: Steps | None, name: str):
    """``progress.step(name)``, or nothing when ``progress`` is None (library helper)."""
    return contextlib.nullcontext() if progress is None else progress.step(name)


def advance(progress: Steps | None, name: str, detail: str = "") -> None:
    """``progress.advance(name)``, unless ``progress`` is None."""
    if progress is not None:
        progress.advance(name, detail)
