"""Where Optuna studies live: storage URLs, connect timeouts, heartbeats, dead workers.

``open_storage`` takes what ``--storage`` says:

==================================  ===================================================
(nothing)                           ``sqlite:///<folder>/sweep.db``, embedded, nothing to start
``sqlite:///PATH``                  an SQLite file (one machine; several processes are fine)
``postgresql://user@host/db``       PostgreSQL through psycopg 3 (many machines); the
                                    SQLAlchemy form ``postgresql+psycopg://`` works too
``mysql+pymysql://...``             any other SQLAlchemy URL Optuna supports
``journal:PATH`` or ``PATH.log``    Optuna's journal file (a shared filesystem, no server)
==================================  ===================================================

Relational storages get a heartbeat: every running trial's worker writes one every
``heartbeat`` seconds, and a trial silent for ``3 heartbeat`` is failed and queued again
(once) with the same parameters by whichever worker looks next.  On top of that, every
trial records its worker: a random UUID per worker process, the process table it ran in
(the boot's id and the PID namespace: two containers with one hostname differ), its PID
and the PID's start time, and the host for messages; a worker that sees the same process
table fails and requeues the trial of a dead process at once, on any storage (the journal
file has no heartbeat), and never the trial of a live worker it cannot see.
A server that cannot be reached is one line after ``CONNECT_TIMEOUT`` seconds.
"""

from __future__ import annotations

import contextlib
import os
import socket
import time
import warnings
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from forcerl_cli.errors import DatabaseError, ForcerlError, redact

CONNECT_TIMEOUT = 5  # [s]
SQLITE_BUSY_TIMEOUT = 60  # [s] an SQLite writer waits this long for another's lock
MAX_RETRY = 1
INTERRUPTED = ("interrupted by a signal (Ctrl-C, SIGTERM or SIGHUP); its runs kept their "
               "checkpoints")
"""the ``failure`` attribute of a trial a signal stopped"""


SWEEP_MARK = "forcerl"
"""user attribute of a study made by ``forcerl sweep`` (its identity: space, base, seeds...)"""
STUDY_MARK = "forcerl_study"
"""user attribute of a study that holds a ``forcerl study``'s cells (entries, seeds...)"""
_HOLDS = {SWEEP_MARK: "a forcerl sweep", STUDY_MARK: "the cells of a forcerl study"}


def other_kind(study: Any, mine: str) -> str | None:
    """What ``study`` holds if another kind of forcerl study than ``mine`` (a ``*_MARK``)
    made it, e.g. ``'a forcerl sweep'``; else None.  Sweeps and study queues may share a
    storage, never a name."""
    return next((what for mark, what in _HOLDS.items()
                 if mark != mine and mark in study.user_attrs), None)


def require_optuna(what: str) -> None:
    """``what`` (a command) needs Optuna: without the ``sweep`` extra, one line saying what
    to install instead of an ImportError's traceback."""
    try:
        import optuna  # noqa: F401
    except ImportError:
        raise DatabaseError(f"{what} needs Optuna, which is not installed: pip install -e "
                            "'.[sweep]' (Optuna and the PostgreSQL driver)") from None


def sqlalchemy_url(url: str) -> str:
    """``postgresql://`` and ``postgres://`` -> ``postgresql+psycopg://`` (psycopg 3)."""
    for prefix in ("postgresql://", "postgres://"):
        if url.startswith(prefix):
            return "postgresql+psycopg://" + url[len(prefix):]
    return url


def default_url(folder: Path) -> str:
    return f"sqlite:///{Path(folder) / 'sweep.db'}"


def _journal_path(url: str) -> Path | None:
    if url.startswith("journal:"):
        return Path(url[len("journal:"):])
    if "://" not in url and (url.endswith(".log") or url.endswith(".journal")):
        return Path(url)
    return None


def _serialise_sqlite_transactions(engine: Any) -> None:
    """Make every transaction on an SQLite storage take the write lock when it begins.

    Optuna hands a waiting trial to one process by reading it ``FOR UPDATE``, checking it
    is still waiting and marking it running; SQLite has no row locks and ignores ``FOR
    UPDATE``, so two processes could both read "waiting" and both run the trial (about one
    trial in five with four workers popping at once).  ``BEGIN IMMEDIATE`` (SQLAlchemy's
    recipe for SQLite transactions) serialises the read with the write.  PostgreSQL and
    MySQL lock the row and need none of this.
    """
    from sqlalchemy import event

    @event.listens_for(engine, "connect")
    def _no_driver_begin(dbapi_connection: Any, _record: Any) -> None:
        dbapi_connection.isolation_level = None  # the driver's own deferred BEGIN: off

    @event.listens_for(engine, "begin")
    def _begin_immediate(connection: Any) -> None:
        connection.exec_driver_sql("BEGIN IMMEDIATE")

    engine.dispose()  # the connections opened while creating the storage lack the hook


def open_storage(url: str, heartbeat: float = 10.0) -> Any:
    """An Optuna storage for ``url`` (see the module docstring); raises ``DatabaseError``
    (``field="storage"``)."""
    import optuna  # noqa: F401  (missing: an ImportError, as require_optuna explains)

    journal = _journal_path(url)
    if journal is not None:
        return _journal_storage(url, journal)
    if "://" not in url:
        raise DatabaseError(f"storage {redact(url)!r}: expected a URL such as sqlite:///sweep.db, "
                            "postgresql://user@host/db or journal:PATH", field="storage")
    full = sqlalchemy_url(url)
    connect = _connect_args(url, full)
    try:
        return _rdb_storage(full, connect, heartbeat)
    except ModuleNotFoundError as exc:
        raise DatabaseError(f"storage {redact(url)}: the database driver {exc.name!r} is "
                            "not installed (pip install 'forcerl[sweep]')",
                            field="storage") from None
    except Exception as exc:  # SQLAlchemy's OperationalError and friends
        raise DatabaseError(f"storage {redact(url)}: cannot open the database: "
                            f"{_cause(exc)}", field="storage") from None


def _journal_storage(url: str, journal: Path) -> Any:
    from optuna.storages.journal import JournalStorage

    from forcerl_cli.experiments.journal_file import checked_backend

    if not journal.parent.is_dir():
        raise DatabaseError(f"storage {redact(url)}: no such folder {journal.parent}",
                            field="storage")
    return JournalStorage(checked_backend(journal))  # random bytes, a torn record: one line


def _connect_args(url: str, full: str) -> dict[str, Any]:
    """The driver's connect arguments for the SQLAlchemy URL ``full`` (of ``url``): a busy
    timeout for SQLite, whose folder must exist, a connect timeout for a server."""
    scheme = full.split("://", 1)[0]
    if scheme.startswith("sqlite"):
        path = full.split(":///", 1)[-1]
        if path and not Path(path).parent.is_dir():
            raise DatabaseError(f"storage {redact(url)}: no such folder {Path(path).parent}",
                                field="storage")
        return {"timeout": SQLITE_BUSY_TIMEOUT}
    if scheme.startswith("postgresql") or scheme.startswith("mysql"):
        return {"connect_timeout": CONNECT_TIMEOUT}
    return {}


_CREATE_RACE = ("already exists", "duplicate key", "unique constraint", "locked")
"""what a database says when two processes create the tables of a new database at once"""


def _rdb_storage(full: str, connect: dict[str, Any], heartbeat: float) -> Any:
    """An ``RDBStorage`` with a heartbeat and one retry of a dead trial, created again
    (up to five times) while another process is creating the same tables."""
    import optuna
    from optuna.storages import RDBStorage

    retry = getattr(optuna.storages, "RetryHeartbeatStaleTrialCallback", None) or \
        optuna.storages.RetryFailedTrialCallback
    for attempt in range(5):
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                storage = RDBStorage(full, engine_kwargs={"connect_args": connect,
                                                          "pool_pre_ping": True},
                                     heartbeat_interval=max(1, round(heartbeat)),
                                     grace_period=max(3, round(3 * heartbeat)),
                                     failed_trial_callback=retry(max_retry=MAX_RETRY))
            if full.startswith("sqlite"):
                _serialise_sqlite_transactions(storage.engine)
            return storage
        except Exception as exc:
            if attempt == 4 or not any(m in str(exc).lower() for m in _CREATE_RACE):
                raise
            time.sleep(0.2 + 0.3 * attempt)
    raise AssertionError("unreachable")


def _cause(exc: BaseException) -> str:
    """The first line of the driver's message under an SQLAlchemy error (or of ``exc``)."""
    first = str(getattr(exc, "orig", None) or exc).strip().splitlines()
    return first[0] if first else type(exc).__name__


def _database_error(exc: BaseException) -> BaseException | None:
    """The database error behind ``exc`` (Optuna may re-raise another exception while
    handling it), or None."""
    from sqlalchemy.exc import SQLAlchemyError

    seen: set[int] = set()
    e: BaseException | None = exc
    while e is not None and id(e) not in seen:
        if isinstance(e, SQLAlchemyError):
            return e
        seen.add(id(e))
        e = e.__cause__ or e.__context__
    return None


@contextlib.contextmanager
def database_lost(url: str) -> Iterator[None]:
    """A worker's storage calls: a database that fails mid-sweep (a stopped server, a
    dropped connection, a full disk) is one ``DatabaseError`` line instead of a traceback.
    The running trial stays RUNNING in the database; once it works again, the heartbeat (or
    this host's dead-process check) fails it and queues it again."""
    try:
        yield
    except ForcerlError:
        raise
    except Exception as exc:
        lost = _database_error(exc)
        if lost is None:
            raise
        raise DatabaseError(f"storage {redact(url)}: the database failed mid-run "
                            f"({_cause(lost)}); the runs keep their checkpoints, and the "
                            "same command continues once it works again",
                            field="storage") from None


# -- who runs a trial --------------------------------------------------------------------
_worker_id: list[tuple[int, str]] = []  # (pid, id): a forked child makes its own


def worker_id() -> str:
    """This worker process's identity: a random UUID, made once per process (never shared
    with a forked child), so two workers never share one, whatever their host and PID."""
    import uuid

    if not _worker_id or _worker_id[0][0] != os.getpid():
        _worker_id[:] = [(os.getpid(), uuid.uuid4().hex)]
    return _worker_id[0][1]


def _machine() -> str:
    """Which process table this process sees: the boot's random id and the inode of this
    PID namespace.  Two containers with the same hostname differ here, so a worker judges
    by PID only the processes it can see (the others are left to the heartbeat)."""
    try:
        with open("/proc/sys/kernel/random/boot_id") as fh:
            boot = fh.read().strip()
        return f"{boot}/{os.stat('/proc/self/ns/pid').st_ino}"
    except OSError:
        return ""


def _started(pid: int) -> int | None:
    """The start time of process ``pid`` (clock ticks since boot), or None: with the PID it
    names one process, even after the PID is reused."""
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return int(fh.read().rsplit(")", 1)[1].split()[19])
    except (OSError, ValueError, IndexError):
        return None


def worker_tag(trial_number: int) -> dict[str, Any]:
    """The ``worker`` user attribute of a trial (a retried copy inherits its original's
    attributes; the trial number tells whose they are): the worker's UUID, its process
    table (``_machine``), PID and start time, and the host and PID for messages."""
    return {"id": worker_id(), "host": socket.gethostname(), "pid": os.getpid(),
            "machine": _machine(), "started": _started(os.getpid()), "trial": trial_number}


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    # a zombie (a dead child not yet reaped) counts as dead
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return True


def _gone(w: dict[str, Any]) -> bool:
    """Whether the worker of tag ``w`` has certainly died: it ran in this process table
    and its process is gone (or its PID now names another process).  A worker this process
    cannot see (another container, another machine, an old tag) is never judged here."""
    machine = _machine()
    pid = w.get("pid")
    if not machine or w.get("machine") != machine or not isinstance(pid, int) or \
            isinstance(pid, bool) or w.get("id") == worker_id():
        return False
    if not _alive(pid):
        return True
    return w.get("started") is not None and _started(pid) not in (None, w["started"])


def optimize(study: Any, objective: Callable[[Any], float], say: Callable[[str], None],
             **kwargs: Any) -> None:
    """``study.optimize(objective, **kwargs)``, going on when a trial this worker ran was
    ended meanwhile by another worker (failed as stale when this worker's heartbeat stalled
    past the grace period, e.g. on a suspended machine): Optuna then cannot store the
    result, whether the objective returned, was pruned or failed, and raises; the result is
    dropped, and the retry that failing queued runs the trial again.  An exception of the
    objective other than a pruning, a signal or one of ``catch`` is raised as it was."""
    import optuna

    current: list[int] = []  # the trial whose objective ran last
    raised: list[BaseException] = []  # what it raised, if anything

    def tracked(trial: Any) -> float:
        current[:] = [trial._trial_id]
        raised.clear()
        try:
            return objective(trial)
        except BaseException as exc:
            raised.append(exc)
            raise

    try:
        study.optimize(tracked, **kwargs)
    except (ValueError, AssertionError) as exc:
        # storing the result failed: "Cannot tell a FAIL trial." (or, for a failed one,
        # the assertion Optuna's logging of it trips over)
        told = str(exc).startswith("Cannot tell a") or str(exc) == "Should not reach."
        if not (told and current) or (raised and raised[0] is exc):
            raise
        t = study._storage.get_trial(current[0])
        if not t.state.is_finished():
            raise
        say(f"trial {t.number} was ended by another worker while this one ran it "
            f"(now {t.state.name.lower()}); its result is dropped, the retry runs it")
        expected = (optuna.TrialPruned, KeyboardInterrupt, *kwargs.get("catch", ()))
        if raised and not isinstance(raised[0], expected):
            raise raised[0] from None


def work(open_study: Callable[[], Any],
         objective_for: Callable[[list[bool]], Callable[[Any], float]],
         pending: Callable[[Any], bool], url: str, say: Callable[[str], None],
         catch: tuple[type[Exception], ...], poll: float = 1.0) -> None:
    """The loop of a storage worker (``forcerl sweep``, ``forcerl study --storage``): run
    trials of ``open_study()`` while ``pending(study)``, then wait for the trials other
    workers run (failing and requeueing those of dead workers) until none runs.

    Ctrl-C, SIGTERM and SIGHUP set the flag ``objective_for(flag)``'s objective reads
    (``runner.stop_on_sigint``): it fails its trial (saying why in ``failure``), no trial
    starts after it, and ``KeyboardInterrupt`` is raised.  A database failure is one line
    (``database_lost``)."""
    from optuna.trial import TrialState

    from forcerl_cli.runs.signals import stop_on_sigint

    with stop_on_sigint() as stop, database_lost(url):
        study = open_study()
        objective = objective_for(stop)

        def enough(study: Any, _trial: Any) -> None:
            if stop[0] or not pending(study):
                study.stop()

        while not stop[0]:
            for n in reap_dead_trials(study):
                say(f"trial {n}: its worker died; marked failed and queued again")
            if pending(study):
                optimize(study, objective, say, callbacks=[enough], catch=catch,
                         gc_after_trial=False)
                continue
            if not study.get_trials(deepcopy=False, states=(TrialState.RUNNING,)):
                return
            time.sleep(poll)
    raise KeyboardInterrupt


def reap_dead_trials(study: Any) -> list[int]:
    """Fail (and requeue once, like the heartbeat does) the running trials of this host whose
    worker process is gone; then let the storage's heartbeat fail stale ones.  Returns the
    numbers of the trials failed here."""
    import optuna
    from optuna.trial import TrialState

    storage = study._storage
    failed = []
    for t in study.get_trials(deepcopy=False, states=(TrialState.RUNNING,)):
        w = t.user_attrs.get("worker") or {}
        if not isinstance(w, dict) or w.get("trial") != t.number or not _gone(w):
            continue
        try:  # the reason first: a finished trial takes no attributes
            storage.set_trial_user_attr(t._trial_id, "failure",
                                        f"worker process {w['pid']} on {w.get('host')} "
                                        f"(worker {w.get('id')}) died mid-trial")
            if not storage.set_trial_state_values(t._trial_id, state=TrialState.FAIL):
                continue
        except optuna.exceptions.UpdateFinishedTrialError:
            continue
        retry = getattr(optuna.storages, "RetryHeartbeatStaleTrialCallback", None) or \
            optuna.storages.RetryFailedTrialCallback
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            retry(max_retry=MAX_RETRY)(study, storage.get_trial(t._trial_id))
        failed.append(t.number)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        optuna.storages.fail_stale_trials(study)
    return failed
