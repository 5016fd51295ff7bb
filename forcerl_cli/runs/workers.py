"""Worker processes of seed groups and studies: stopped together, never outliving the leader.

``pool(n)`` is a ``ProcessPoolExecutor`` (spawn) whose workers run ``init``:

- on Linux, ``prctl(PR_SET_PDEATHSIG, SIGTERM)`` asks the kernel to send the worker SIGTERM
  when the leader dies, however it dies (SIGKILL included); everywhere, a watch thread
  polls the parent PID as a fallback and ends an idle worker at once;
- a worker whose leader is gone is *orphaned*: ``stop_requested()`` is true from then on
  (it also compares ``os.getppid()`` itself, so a chunk boundary notices the death even
  before the watch thread does), so a training seed stops at its next chunk with its
  checkpoint saved, and the worker takes no further job from the pool's queue (a job
  already queued returns at once without creating its folder); the worker exits as soon
  as its run is saved;
- SIGINT is ignored while idle: a Ctrl-C in the terminal reaches the whole process group,
  and only the leader decides what stops (a worker dying of it would break the pool);
- ``stop_requested()`` reads an event the leader sets on Ctrl-C, SIGTERM or SIGHUP
  (``runner.stop_on_sigint(on_stop)``); a training worker polls it between chunks, so it
  saves its checkpoint and returns its summary with status ``interrupted``.

``follow_parent()`` is the same for a process started by hand (``run_alongside``: the extra
workers of ``forcerl sweep --jobs`` and of a distributed study, or a helper process).

``alive_children()`` lists this process's live child PIDs from ``/proc`` (tests use it to
check that no worker survives).
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import signal
import sys
import threading
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

PR_SET_PDEATHSIG = 1
WATCH_SECONDS = 0.5
GRACE_SECONDS = 120.0  # a busy worker's time to checkpoint after the leader died

_stop: Any = None
_parent: int | None = None  # the leader's PID, once this process follows one
_orphaned = threading.Event()  # the leader is gone: no new work, stop at the next chunk
_busy = threading.Event()
_idle = threading.Event()  # set whenever no run is in training


def _die_with_parent(parent_pid: int) -> None:
    if sys.platform.startswith("linux"):
        with contextlib.suppress(OSError, AttributeError):
            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(PR_SET_PDEATHSIG, int(signal.SIGTERM), 0, 0, 0)
    threading.Thread(target=_watch, args=(parent_pid,), daemon=True,
                     name="forcerl-parent-watch").start()


def _watch(parent_pid: int) -> None:
    while os.getppid() == parent_pid:
        time.sleep(WATCH_SECONDS)
    _orphaned.set()  # from here no job starts (``stop_requested``)
    if _busy.is_set():  # training: the SIGTERM makes it checkpoint and stop
        os.kill(os.getpid(), signal.SIGTERM)
        _idle.wait(GRACE_SECONDS)  # its run saved (the grace only bounds a stuck save)
    os._exit(1)


def orphaned() -> bool:
    """Whether this process followed a leader that is gone (checked directly, not only by
    the watch thread: the portable check between chunks)."""
    if _orphaned.is_set():
        return True
    if _parent is not None and os.getppid() != _parent:
        _orphaned.set()
        return True
    return False


def init(parent_pid: int, stop_event: Any) -> None:
    """Initializer of every worker process (see the module docstring)."""
    global _stop
    _stop = stop_event
    follow_parent(parent_pid)


def follow_parent(parent_pid: int) -> None:
    """In a child: ignore Ctrl-C (the leader decides what stops) and die with the leader."""
    global _parent
    _parent = parent_pid
    _idle.set()
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _die_with_parent(parent_pid)
    if os.getppid() != parent_pid:  # the leader died before the kernel could be asked
        _orphaned.set()


INTERRUPTED_EXIT = 130  # a worker stopped by a signal, its trial failed or queued again


def _alongside_main(parent_pid: int, target: Any, args: tuple) -> None:
    """A ``run_alongside`` child: a user error (``errors.error_lines``: a storage lost, a full
    disk) is its one line on stderr and exit status 2, as in the leader."""
    from forcerl_cli.errors import error_lines

    follow_parent(parent_pid)
    try:
        target(*args)
    except KeyboardInterrupt:  # stopped by a signal (the target saved what it had)
        sys.exit(INTERRUPTED_EXIT)
    except Exception as exc:
        lines = error_lines(exc)
        if lines is None:
            raise
        print("\n".join(lines), file=sys.stderr, flush=True)
        sys.exit(2)


def run_alongside(jobs: int, target: Any, args: tuple, here: Any) -> list[int]:
    """Run ``here()`` in this process and ``target(*args)`` in ``jobs - 1`` spawned children
    that follow this process (``follow_parent``); wait for all of them, terminate those left
    when ``here`` fails.  Returns the children's exit codes other than 0, -SIGTERM and
    ``INTERRUPTED_EXIT`` (a child that a signal stopped: it failed or requeued its trial)."""
    import multiprocessing

    ctx = multiprocessing.get_context("spawn")  # numba and fork do not mix well
    procs = [ctx.Process(target=_alongside_main, args=(os.getpid(), target, args), daemon=True)
             for _ in range(max(0, jobs - 1))]
    for p in procs:
        p.start()
    try:
        here()
        for p in procs:
            p.join()
    finally:
        for p in procs:
            if p.is_alive():
                p.terminate()
                p.join(5)
    return [p.exitcode for p in procs
            if p.exitcode not in (0, -signal.SIGTERM, INTERRUPTED_EXIT)]


def stop_requested() -> bool:
    """The leader asked its workers to stop, or is gone (``orphaned``)."""
    return (_stop is not None and _stop.is_set()) or orphaned()


@contextlib.contextmanager
def busy() -> Any:
    """Marks the worker as training (the parent watch then lets it checkpoint first)."""
    _idle.clear()
    _busy.set()
    try:
        yield
    finally:
        _busy.clear()
        _idle.set()


def pool(n: int) -> tuple[ProcessPoolExecutor, Any]:
    """A spawn-context pool of ``n`` workers and the stop event they poll."""
    import multiprocessing

    ctx = multiprocessing.get_context("spawn")  # numba and fork do not mix well
    stop_event = ctx.Event()
    return ProcessPoolExecutor(max_workers=n, mp_context=ctx, initializer=init,
                               initargs=(os.getpid(), stop_event)), stop_event


def alive_children(pid: int | None = None) -> list[int]:
    """PIDs of the live (not zombie) processes whose parent is ``pid`` (default: this one)."""
    pid = os.getpid() if pid is None else pid
    out = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        with contextlib.suppress(OSError, ValueError, IndexError):
            stat = (d / "stat").read_text()
            fields = stat[stat.rindex(")") + 2:].split()
            if int(fields[1]) == pid and fields[0] != "Z":
                out.append(int(d.name))
    return out
