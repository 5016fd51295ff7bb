"""Ctrl-C, SIGTERM and SIGHUP as a flag a training loop checks between chunks.

A handler runs only between two compiled calls, so every call a chunk makes is bounded: a
table's chunk aims at 0.2 s of episodes, and an episode longer than
``sim.compiled.CALL_SUBSTEPS`` substeps is trained in calls of at most that many (its
chunks between them hold no episode, and a run stopped there saves the last whole one);
the greedy probe and unrecorded test rollouts are split the same way (``CompiledArm``).
"""

from __future__ import annotations

import contextlib
import signal
from collections.abc import Callable, Iterator

STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)
_ACTIVE: list[list[bool]] = []  # the flags of the enclosing stop_on_sigint blocks


@contextlib.contextmanager
def stop_on_sigint(on_stop: Callable[[int], None] | None = None) -> Iterator[list[bool]]:
    """Turn Ctrl-C, SIGTERM and SIGHUP into a flag checked between chunks (so state is never
    half-updated); ``on_stop(signum)`` is called at the first one (a group stops its
    workers there).

    Nested uses share the outcome: an inner block starts stopped if a signal reached the
    outer one (a command installs it before taking the run lock and compiling, so a TERM
    during start-up still ends in a saved, interrupted run), and hands a stop back out.
    """
    outer = _ACTIVE[-1] if _ACTIVE else None
    flag = [bool(outer and outer[0])]

    def handler(signum: int, frame: object) -> None:
        if flag[0] and signum == signal.SIGINT:  # a second Ctrl-C while stopping: stop now
            raise KeyboardInterrupt
        first = not flag[0]
        flag[0] = True
        if first and on_stop is not None:
            on_stop(signum)

    previous = {}
    try:
        for sig in STOP_SIGNALS:
            previous[sig] = signal.signal(sig, handler)
    except ValueError:  # not in the main thread
        yield flag
        return
    _ACTIVE.append(flag)
    try:
        yield flag
    finally:
        _ACTIVE.pop()
        for sig, old in previous.items():
            signal.signal(sig, old)
        if outer is not None and flag[0]:
            outer[0] = True
