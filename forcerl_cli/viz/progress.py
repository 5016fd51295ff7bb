"""Progress reporting on stderr: a rich bar with rate and ETA when stderr is a terminal,
plain lines otherwise.  Standard output stays free for the summary (and ``--json``)."""

from __future__ import annotations

import sys
import time
from typing import Any


class Progress:
    """``with Progress(total, 'training') as p: p.advance(n)``; prints to stderr."""

    def __init__(self, total: int, label: str, unit: str = "episodes", quiet: bool = False):
        self.total, self.label, self.unit, self.quiet = total, label, unit, quiet
        self.done = 0
        self._bar: Any = None
        self._t0 = 0.0
        self._next_line = 0.1
        self._first: int | None = None

    def __enter__(self) -> Progress:
        if not self.quiet and sys.stderr.isatty():
            from rich.console import Console
            from rich.progress import (
                BarColumn,
                MofNCompleteColumn,
                TaskProgressColumn,
                TextColumn,
                TimeRemainingColumn,
            )
            from rich.progress import Progress as RichProgress

            self._bar = RichProgress(
                TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                TaskProgressColumn(), TextColumn("{task.fields[rate]}"), TimeRemainingColumn(),
                console=Console(stderr=True), transient=False, redirect_stdout=False)
            self._bar.__enter__()
            self._task = self._bar.add_task(self.label, total=self.total, rate="")
        return self

    def advance(self, n: int) -> None:
        self.done += n
        # the rate counts from the first report on, so a first (compiling) call is left out
        if self._first is None:
            self._first, self._t0 = self.done, time.perf_counter()
        elapsed = time.perf_counter() - self._t0
        rate = (self.done - self._first) / elapsed if elapsed > 0 else 0.0
        shown = f"{rate:,.0f} {self.unit}/s" if rate > 0 else ""
        if self._bar is not None:
            self._bar.update(self._task, advance=n, rate=shown)
        elif not self.quiet and self.done >= self._next_line * self.total:
            print(f"{self.label}: {self.done}/{self.total} {self.unit}"
                  f"{f' ({shown})' if shown else ''}", file=sys.stderr, flush=True)
            self._next_line = (int(self.done * 10 / self.total) + 1) / 10

    def __exit__(self, *exc: object) -> None:
        if self._bar is not None:
            self._bar.__exit__(*exc)
