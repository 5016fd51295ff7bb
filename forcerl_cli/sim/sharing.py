"""Steps shared by threads: inside compiled kernels, threads claim chunks of a step's
copies from one counter, so a thread the OS has descheduled holds up at most the chunk it is
in, never the step (``docs/speed.md``, "Threads and a busy machine").

The control array ``ctl`` (int64, ``N_CTL``): ``ctl[CTL_CLAIM]`` is the open step's tag
times ``2**TAG_SHIFT`` plus the first copy nobody has claimed yet; ``ctl[CTL_DONE]`` the
number of copies finished; ``ctl[CTL_STOP]`` 1 tells the workers to end; ``ctl[CTL_FAILED]``
1 says a worker raised (its chunk will never finish: ``wait_all`` gives up, and
``Workers.check`` raises the worker's error on the calling thread).  ``open_step``
(the calling thread, once the step's inputs are written) opens a step; ``claim`` takes the
next chunk of the step its caller was given, with a compare-and-swap, and returns -1 once
they are all taken or another step is open; ``finished`` counts copies done; ``wait_all``
spins (yielding the CPU) until every copy of the step is done.  A worker is one thread in
one long compiled call that waits for the next step (``await_step``: spinning, yielding the
CPU, for ``SPIN_YIELDS`` yields, then polling every ``POLL_US`` microseconds, less often
when nothing has been stepped for a while), steps
chunks until none is left, and waits again, without the GIL throughout.  The atomics are
sequentially consistent, so the inputs written before a step opens and the outputs of a
chunk counted as finished are visible to the other threads.

``Workers`` starts such threads and stops them (``close``, or when it is collected).  The
kernels that share steps (``sim.kernels``, ``sim.spatial_kernels``) compile these functions
into their own code, so their ``COMPILED_IN`` digests include ``SOURCE_DIGEST`` (this file's
SHA-256): an edit here makes them refuse to import until their digest line is updated, and
that edit discards their cached kernels.
"""

from __future__ import annotations

import hashlib
import os
import threading
import time
import weakref
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numba
import numpy as np
from numba import njit, types
from numba.extending import intrinsic

CTL_CLAIM, CTL_DONE, CTL_STOP, CTL_FAILED = 0, 1, 2, 3
N_CTL = 4
TAG_SHIFT = 20
"""copies per step below 2**TAG_SHIFT; the tag (the step's number) in the bits above"""
MAX_COPIES = 1 << TAG_SHIFT
SPIN_YIELDS = 2000
"""yields a waiting worker spins before it polls (a few hundred microseconds)"""
POLL_US = 100
"""a waiting worker's polling period after that [us], for ``POLLS`` polls (0.1 s) ..."""
POLLS = 1000
IDLE_POLL_US = 10_000
"""... and after those, while nothing is stepped [us]"""

SOURCE_DIGEST = hashlib.sha256(Path(__file__).read_bytes()).hexdigest()[:16]

_yield = types.ExternalFunction("sched_yield", types.int32())
_usleep = types.ExternalFunction("usleep", types.int32(types.uint32))


def _element(context, builder, arrty, arr, i, ity):
    """The address of int64 element ``i`` of the array ``arr``."""
    a = context.make_array(arrty)(context, builder, arr)
    return builder.gep(a.data, [context.cast(builder, i, ity, types.intp)])


@intrinsic
def _compare_exchange(typingctx, arr, i, expected, new):
    """arr[i] = new if arr[i] == expected, atomically: whether it was."""
    sig = types.boolean(arr, i, expected, new)

    def codegen(context, builder, signature, args):
        ptr = _element(context, builder, signature.args[0], args[0], args[1], signature.args[1])
        old = context.cast(builder, args[2], signature.args[2], types.int64)
        value = context.cast(builder, args[3], signature.args[3], types.int64)
        pair = builder.cmpxchg(ptr, old, value, "seq_cst", "seq_cst")
        return builder.extract_value(pair, 1)

    return sig, codegen


@intrinsic
def _fetch_add(typingctx, arr, i, value):
    """arr[i] += value, atomically: the value before."""
    sig = types.int64(arr, i, value)

    def codegen(context, builder, signature, args):
        ptr = _element(context, builder, signature.args[0], args[0], args[1], signature.args[1])
        v = context.cast(builder, args[2], signature.args[2], types.int64)
        return builder.atomic_rmw("add", ptr, v, "seq_cst")

    return sig, codegen


@intrinsic
def _load(typingctx, arr, i):
    """arr[i], read atomically."""
    sig = types.int64(arr, i)

    def codegen(context, builder, signature, args):
        ptr = _element(context, builder, signature.args[0], args[0], args[1], signature.args[1])
        return builder.load_atomic(ptr, "seq_cst", 8)

    return sig, codegen


@intrinsic
def _store(typingctx, arr, i, value):
    """arr[i] = value, atomically."""
    sig = types.void(arr, i, value)

    def codegen(context, builder, signature, args):
        ptr = _element(context, builder, signature.args[0], args[0], args[1], signature.args[1])
        v = context.cast(builder, args[2], signature.args[2], types.int64)
        builder.store_atomic(v, ptr, "seq_cst", 8)

    return sig, codegen


if numba.config.DISABLE_JIT:  # plain Python (tests/test_nojit.py): the same, under a lock
    _lock = threading.Lock()

    def _compare_exchange(arr, i, expected, new):  # type: ignore[no-redef]
        with _lock:
            if arr[i] != expected:
                return False
            arr[i] = new
            return True

    def _fetch_add(arr, i, value):  # type: ignore[no-redef]
        with _lock:
            old = int(arr[i])
            arr[i] = old + value
            return old

    def _load(arr, i):  # type: ignore[no-redef]
        return int(arr[i])

    def _store(arr, i, value):  # type: ignore[no-redef]
        arr[i] = value

    def _yield():  # type: ignore[no-redef]
        time.sleep(0)

    def _usleep(us):  # type: ignore[no-redef]
        time.sleep(us * 1e-6)


@njit(cache=True, inline="always")
def open_step(ctl, tag):
    """Open the step tagged ``tag`` (the previous one finished): nothing claimed or done."""
    _store(ctl, CTL_DONE, 0)
    _store(ctl, CTL_CLAIM, tag << TAG_SHIFT)


@njit(cache=True)
def begin(ctl, tag):
    """``open_step`` for a caller in Python, who then does other work before its own kernel
    joins the step (``sim.spatial``)."""
    open_step(ctl, tag)


@njit(cache=True, inline="always")
def await_step(ctl, tag):
    """The tag of the next step after ``tag`` once it opens, or -1 once the workers are told
    to stop."""
    spins = 0
    while True:
        if _load(ctl, CTL_STOP) != 0:
            return -1
        now = _load(ctl, CTL_CLAIM) >> TAG_SHIFT
        if now != tag:
            return now
        spins += 1
        if spins <= SPIN_YIELDS:
            _yield()
        else:
            _usleep(np.uint32(POLL_US if spins <= SPIN_YIELDS + POLLS else IDLE_POLL_US))


@njit(cache=True, inline="always")
def claim(ctl, tag, n, chunk):
    """The first copy of the next chunk (up to ``chunk`` copies of ``n``) of the step tagged
    ``tag``, claimed for the caller; -1 when none is left or another step is open."""
    while True:
        word = _load(ctl, CTL_CLAIM)
        start = word & (MAX_COPIES - 1)
        if (word >> TAG_SHIFT) != tag or start >= n:
            return -1
        if _compare_exchange(ctl, CTL_CLAIM, word, word + min(chunk, n - start)):
            return start


@njit(cache=True, inline="always")
def finished(ctl, count):
    """``count`` more copies of the open step are done."""
    _fetch_add(ctl, CTL_DONE, count)


@njit(cache=True, inline="always")
def wait_all(ctl, n):
    """Until all ``n`` copies of the open step are done (a chunk another thread still steps),
    or a worker has failed."""
    while _load(ctl, CTL_DONE) < n and _load(ctl, CTL_FAILED) == 0:
        _yield()


def default_threads(n_copies: int) -> int:
    """The threads to share steps of ``n_copies`` copies among where the caller names none
    (spatial training and evaluation): one per CPU this process may use, at most
    ``NUMBA_NUM_THREADS`` (so that the cap numba's own threads obey holds here too) and at
    most one per copy.  The result does not depend on it (bit for bit)."""
    cpus = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return max(1, min(cpus or 1, int(numba.config.NUMBA_NUM_THREADS), n_copies))


class Workers:
    """``threads`` - 1 worker threads, each running ``serve(*args, ctl)`` once: a compiled
    loop that waits for a step, steps chunks of it and waits again, until told to stop
    (module docstring).  ``ctl`` is theirs and the calling thread's, whose own kernel opens
    each step, steps chunks too and waits for the rest.  Stopped by ``close`` or when
    collected."""

    def __init__(self, threads: int, n_copies: int, serve: Callable[..., Any],
                 args: tuple[Any, ...]):
        if threads < 2 or not 1 <= n_copies < MAX_COPIES:
            raise ValueError(f"threads {threads}, n_copies {n_copies}: need threads >= 2 and "
                             f"1 <= n_copies < {MAX_COPIES}")
        self.threads = threads
        self.ctl = np.zeros(N_CTL, np.int64)
        self.tag = 0
        self._errors: list[BaseException] = []
        self._threads = [threading.Thread(target=_serve, daemon=True,
                                          args=(serve, (*args, self.ctl), self._errors),
                                          name=f"forcerl-step-{k + 1}")
                         for k in range(threads - 1)]
        for t in self._threads:
            t.start()
        self._stop = weakref.finalize(self, _stop, self.ctl)

    def next_tag(self) -> int:
        """The tag of the step about to open."""
        self.tag += 1
        return self.tag

    def check(self) -> None:
        """Raise, on the calling thread, the error a worker died of (the step it was in is
        incomplete: the caller's arrays are not to be trusted)."""
        if self.ctl[CTL_FAILED]:
            raise RuntimeError(f"a stepping thread failed: {self._errors[0]!r}"
                               if self._errors else "a stepping thread failed")

    def close(self) -> None:
        """Stop the workers and wait for them (idempotent)."""
        self._stop()
        for t in self._threads:
            t.join(timeout=1.0)
        self._threads = []


def _serve(serve: Callable[..., Any], args: tuple[Any, ...],
           errors: list[BaseException]) -> None:
    # a worker thread: the compiled loop, and its error kept for ``Workers.check``
    try:
        serve(*args)
    except BaseException as e:  # noqa: BLE001 (re-raised on the calling thread by ``check``)
        errors.append(e)
        args[-1][CTL_FAILED] = 1


def _stop(ctl: np.ndarray) -> None:
    ctl[CTL_STOP] = 1
