"""What every benchmark here shares: sustained figures, the load beside them, contention.

A figure is the **median of at least 5 repeats**, each a **window of at least 1 s** of work
(a rate: work done in the window over its length), the contenders timed in turn so that a
change of the machine's load hits them alike.  Beside each figure goes the 1-minute load
average over its windows (``os.getloadavg``, min-max), and the worst repeat.  ``Contention``
starts a busy process pinned to one CPU for the duration, so that "another process holds one
core" is a case anyone can reproduce.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field

MIN_SECONDS, MIN_REPEATS = 1.0, 5


def load() -> float:
    """The 1-minute load average."""
    return os.getloadavg()[0]


@dataclass
class Figure:
    """The repeats of one contender: rates [work/s] and the load at each window's start."""

    rates: list[float] = field(default_factory=list)
    loads: list[float] = field(default_factory=list)

    @property
    def median(self) -> float:
        return statistics.median(self.rates)

    @property
    def worst(self) -> float:
        return min(self.rates)

    def load_text(self) -> str:
        return f"load {min(self.loads):.1f}-{max(self.loads):.1f}"


def add_arguments(ap: argparse.ArgumentParser, seconds: float = MIN_SECONDS,
                  repeats: int = MIN_REPEATS) -> None:
    """``--seconds``, ``--repeats`` and ``--contention``, with the minimums checked."""
    ap.add_argument("--seconds", type=float, default=seconds,
                    help=f"length of one timed window [s] (>= {MIN_SECONDS:g})")
    ap.add_argument("--repeats", type=int, default=repeats,
                    help=f"windows per figure; the median is reported (>= {MIN_REPEATS})")
    ap.add_argument("--contention", action="store_true",
                    help="a busy process holds one CPU (pinned to it) for the whole run")


def check_arguments(ap: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    if args.seconds < MIN_SECONDS:
        ap.error(f"--seconds {args.seconds:g}: must be >= {MIN_SECONDS:g} (sustained windows)")
    if args.repeats < MIN_REPEATS:
        ap.error(f"--repeats {args.repeats}: must be >= {MIN_REPEATS} (a median of repeats)")


def window(fn: Callable[[int], int], chunk: int, seconds: float) -> float:
    """Rate of ``fn(chunk) -> work done``, called until ``seconds`` have passed."""
    done, t0 = 0, time.perf_counter()
    while True:
        done += fn(chunk)
        elapsed = time.perf_counter() - t0
        if elapsed >= seconds:
            return done / elapsed


def chunk_for(fn: Callable[[int], int], target: float = 0.02) -> int:
    """The ``n`` for which ``fn(n)`` takes about ``target`` seconds (after a warm-up call)."""
    fn(1)
    n = 1
    while True:
        t0 = time.perf_counter()
        fn(n)
        dt = time.perf_counter() - t0
        if dt > target / 4:
            return max(1, int(n * target / dt))
        n *= 4


def measure(contenders: dict[str, Callable[[int], int]], seconds: float,
            repeats: int) -> dict[str, Figure]:
    """``repeats`` windows of ``seconds`` per contender, the contenders in turn."""
    chunks = {name: chunk_for(fn) for name, fn in contenders.items()}
    figures = {name: Figure() for name in contenders}
    for _ in range(repeats):
        for name, fn in contenders.items():
            figures[name].loads.append(load())
            figures[name].rates.append(window(fn, chunks[name], seconds))
    return figures


def ratio_text(ours: Figure, anchor: Figure) -> str:
    """The median and the worst of the per-repeat ratios (windows next to each other)."""
    ratios = [a / b for a, b in zip(ours.rates, anchor.rates, strict=True)]
    return f"{statistics.median(ratios):.1f}x (worst repeat {min(ratios):.1f}x)"


def timed_repeats(fn: Callable[[], object], repeats: int) -> tuple[list[float], list[float]]:
    """Wall seconds of ``repeats`` calls of ``fn`` and the load before each."""
    secs, loads = [], []
    for _ in range(repeats):
        loads.append(load())
        t0 = time.perf_counter()
        fn()
        secs.append(time.perf_counter() - t0)
    return secs, loads


def seconds_text(secs: list[float], loads: list[float]) -> str:
    """Median and worst of repeated wall times, with their load."""
    return (f"median {statistics.median(secs):.3f} s, worst {max(secs):.3f} s "
            f"(n={len(secs)}, load {min(loads):.1f}-{max(loads):.1f})")


class Contention:
    """A busy Python process pinned to the last CPU while the ``with`` block runs."""

    def __init__(self, active: bool = True):
        self.active = active
        self.process: subprocess.Popen[bytes] | None = None
        self.cpu: int | None = None

    def __enter__(self) -> Contention:
        if self.active:
            self.cpu = max(os.sched_getaffinity(0))
            self.process = subprocess.Popen([sys.executable, "-c", "while True: pass"])
            os.sched_setaffinity(self.process.pid, {self.cpu})
            time.sleep(0.5)  # running, and the load average starting to show it
        return self

    def __exit__(self, *exc: object) -> None:
        if self.process is not None:
            self.process.kill()
            self.process.wait()

    def text(self) -> str:
        if self.process is None:
            return "no contention"
        return f"contention: a busy process pinned to CPU {self.cpu}"
