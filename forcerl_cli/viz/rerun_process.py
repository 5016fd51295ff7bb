"""``viz.RerunSink`` in a child process, so that Rerun costs training (almost) nothing.

``import rerun`` alone takes about 0.5 s; the logging itself well under 0.1 s for a
1000-episode run.  ``RerunProcess.start()`` is called at the very beginning of ``train`` /
``resume``: a spawned child imports rerun on the second core while this process loads the
config, numba and trains.  This process never imports rerun; it sends pickled messages over
a pipe, from a sender thread so that a child still importing never blocks training:

==============================  ======================================================
``("open", kind, cfg, plan)``   open the recording (``viz.open_planned``), ``RerunSink``
``("chunk", payload)``          ``RerunSink.log_payload(viz.chunk_payload(...))``
``("eval", row)``               ``viz.log_evaluation_point``: greedy success per episode
``("close", status)``           log the status, flush, disconnect, exit
==============================  ======================================================

The child answers ``("opened", target)`` once the recording is open (``open`` waits for it, so
a recording that cannot be written stops the command before training starts), and
``("done", target)`` or ``("error", text)`` before it exits.  A recording that fails later
leaves ``lost`` set: the command reports its run, then exits non-zero naming what was lost.
The child ignores Ctrl-C (the training loop handles it and closes the sink), and when the
pipe ends without a close message (this process died) it finishes the recording with the
status ``aborted``.
"""

from __future__ import annotations

import contextlib
import os
import pickle
import queue
import sys
import threading
import time
from pathlib import Path
from typing import Any

CLOSE_TIMEOUT = 30.0  # seconds close() waits for the child to finish the recording
OPEN_TIMEOUT = 60.0  # seconds open() waits for the child to import rerun and open the sinks


def _child(conn: Any) -> None:
    """The child's main: import rerun first, then serve messages until close or EOF."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent stops training and closes us
    try:
        from forcerl_cli.viz.rerun_log import quiet_rerun_log

        quiet_rerun_log()  # its failures reach the user as the parent's one line
        import rerun  # noqa: F401  (the point of the process: overlap this import)

        sink, status = _serve(conn)
        target = None
        if sink is not None:
            sink.close(status)
            target = getattr(sink.rec, "recording_target", None)
        _answer(conn, ("done", None if target is None else str(target)))
    except BaseException as exc:  # report in one line through the parent, then exit 1
        from forcerl_cli.errors import ForcerlError

        text = str(exc) if isinstance(exc, ForcerlError) else f"{type(exc).__name__}: {exc}"
        _answer(conn, ("error", (text.splitlines() or [type(exc).__name__])[0]))
        sys.exit(1)
    # the recording is flushed and disconnected: skip the interpreter's (and rerun's) teardown
    sys.stderr.flush()
    os._exit(0)


def _serve(conn: Any) -> tuple[Any, str]:
    """The messages of the module doc until close or EOF: (the ``RerunSink`` or None, the
    status to close it with; ``aborted`` when the parent died without a close)."""
    from forcerl_cli.viz import rerun_log as viz

    sink: Any = None
    while True:
        try:
            kind, *args = pickle.loads(conn.recv_bytes())
        except EOFError:
            return sink, "aborted"
        if kind == "open":
            what, cfg, plan = args
            sink = viz.RerunSink(cfg, viz.open_planned(what, plan))
            target = getattr(sink.rec, "recording_target", None)
            _answer(conn, ("opened", None if target is None else str(target)))
        elif kind == "close":
            return sink, args[0]
        elif sink is not None and kind == "chunk":
            sink.log_payload(args[0])
        elif sink is not None and kind == "eval":
            viz.log_evaluation_point(sink.rec, args[0])


def _answer(conn: Any, msg: tuple[Any, ...]) -> None:
    with contextlib.suppress(OSError):
        conn.send(msg)


class RerunProcess:
    """A ``runner.Sink`` whose Rerun work happens in a child process (see the module doc)."""

    def __init__(self, process: Any, conn: Any, say: Any = None):
        self._process, self._conn = process, conn
        self._say = say or (lambda m: print(f"rerun: {m}", file=sys.stderr, flush=True))
        self._queue: queue.SimpleQueue[bytes | None] = queue.SimpleQueue()
        self._broken = False
        self._closed = False
        self._opened = False
        self.target: Path | None = None
        self.lost: str | None = None  # what the recording lost, if it failed after opening
        self._sender = threading.Thread(target=self._send_all, name="rerun-sender",
                                        daemon=True)
        self._sender.start()

    @classmethod
    def start(cls, say: Any = None) -> RerunProcess:
        """Spawn the child now; it starts importing rerun at once."""
        import multiprocessing

        ctx = multiprocessing.get_context("spawn")
        parent_end, child_end = ctx.Pipe(duplex=True)
        process = ctx.Process(target=_child, args=(child_end,), name="forcerl-rerun",
                              daemon=True)
        process.start()
        child_end.close()  # so that the child's death shows as a broken pipe here
        return cls(process, parent_end, say)

    # -- sending ----------------------------------------------------------------------------
    def _send_all(self) -> None:
        while (data := self._queue.get()) is not None:
            if self._broken:
                continue
            try:
                self._conn.send_bytes(data)
            except OSError:  # the child is gone; close() says so
                self._broken = True

    def _put(self, *msg: Any) -> None:
        if not self._closed:
            self._queue.put(pickle.dumps(msg, protocol=pickle.HIGHEST_PROTOCOL))

    def open(self, kind: str, cfg: Any, plan: Any, timeout: float = OPEN_TIMEOUT) -> None:
        """Open the recording in the child (``plan``: ``viz.plan_sinks``, done here) and wait
        until it is open: a ``StorageError`` if it cannot be."""
        from forcerl_cli.errors import StorageError

        self.target = plan.target
        self._put("open", kind, cfg, plan)
        answer: tuple[Any, ...] | None = None
        try:
            if self._conn.poll(timeout):
                answer = self._conn.recv()
        except (EOFError, OSError):
            pass
        if answer is not None and answer[0] == "opened":
            self._opened = True
            if answer[1] is not None:
                self.target = Path(answer[1])
            return
        self._broken = True
        why = (answer[1] if answer is not None and answer[0] == "error" else
               f"the recording process did not open it within {timeout:g} s" if
               self._process.is_alive() else
               f"the recording process died (exit code {self._process.exitcode})")
        where = f"{self.target}: " if self.target is not None and str(self.target) not in why \
            else ""
        raise StorageError(f"rerun: {where}{why}")

    def chunk(self, cfg: Any, chunk: Any, agent: Any) -> None:
        from forcerl_cli.viz.rerun_log import chunk_payload

        self._put("chunk", chunk_payload(cfg, chunk, agent))

    def evaluation(self, cfg: Any, row: dict[str, Any]) -> None:
        """A greedy evaluation during training (``evaluations.csv`` row) to the child."""
        self._put("eval", dict(row))

    # -- the end ----------------------------------------------------------------------------
    def close(self, status: str, timeout: float = CLOSE_TIMEOUT) -> None:
        """Send the close message and wait (at most ``timeout`` s) for the recording."""
        if self._closed:
            return
        if not self._opened:  # nothing recorded yet (the command failed early): just stop it
            self._closed = True
            self._queue.put(None)
            self._process.terminate()
            self._process.join(1.0)
            self._conn.close()
            return
        self._put("close", status)
        self._closed = True
        self._queue.put(None)
        deadline = time.monotonic() + timeout
        self._sender.join(max(0.0, deadline - time.monotonic()))
        answer: tuple[Any, ...] | None = None
        try:
            if self._conn.poll(max(0.0, deadline - time.monotonic())):
                answer = self._conn.recv()
        except (EOFError, OSError):
            pass
        self._process.join(max(0.1, deadline - time.monotonic()))
        if self._process.is_alive():
            self._process.terminate()
            self._process.join(1.0)
            self.lost = (f"the recording process did not finish within {timeout:g} s and "
                         "was stopped")
        elif answer is not None and answer[0] == "error":
            self.lost = f"the recording failed ({answer[1]})"
        elif answer is None or self._process.exitcode != 0:
            self.lost = f"the recording process died (exit code {self._process.exitcode})"
        elif answer[1] is not None:
            self.target = Path(answer[1])
        if self.lost is not None:
            what = f"{self.target} is incomplete" if self.target else "the live view is cut"
            self.lost = f"rerun: {self.lost}; {what}"
        self._conn.close()

    def __enter__(self) -> RerunProcess:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close("aborted")  # a no-op after the training loop's own close
