"""One writer per run folder: an exclusive OS lock held for a writer's whole life.

``train`` and ``resume`` (and every seed of a group) take ``RunLock(run_dir)`` before they
write anything.  The lock is ``fcntl.flock`` on ``run_dir/.lock``; the file also records the
holder's PID and command line, so a second writer is refused at once with one line naming
them.  The OS releases a ``flock`` when its holder dies, however it dies, so a lock left by
a killed process is simply taken over (its stale record is overwritten).

Temporary files carry their writer's PID (``.NAME.pid<pid>.<random>.tmp``, see
``storage.atomic_open``); ``sweep_stale_temporaries`` deletes only those whose process is
provably dead (no such PID), never another live process's.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import os
import re
from pathlib import Path
from typing import Any

from forcerl_cli.errors import ForcerlError

LOCK_FILE = ".lock"
_TMP_PID = re.compile(r"^\..+\.pid(\d+)\.(?:[A-Za-z0-9_]+\.)?tmp$")


class RunLockedError(ForcerlError):
    """Another live process writes this run folder."""


def pid_alive(pid: int) -> bool:
    """True unless ``pid`` provably names no process (``kill(pid, 0)`` says ESRCH)."""
    if pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except OSError as exc:
        return exc.errno != errno.ESRCH  # EPERM: it exists, owned by someone else
    return True


def temp_pid(name: str) -> int | None:
    """The writer PID a temporary file's name carries, or None for a foreign name."""
    m = _TMP_PID.match(name)
    return int(m.group(1)) if m else None


def sweep_stale_temporaries(folder: Path) -> list[Path]:
    """Delete the temporary files in ``folder`` whose writer process is dead."""
    import shutil

    removed = []
    with contextlib.suppress(OSError):
        for p in Path(folder).iterdir():
            pid = temp_pid(p.name)
            if pid is not None and pid != os.getpid() and not pid_alive(pid):
                with contextlib.suppress(OSError):
                    if p.is_dir() and not p.is_symlink():
                        shutil.rmtree(p)
                    else:
                        p.unlink()
                    removed.append(p)
    return removed


def read_holder(run_dir: Path) -> dict[str, Any]:
    """The PID and command recorded in the lock file (empty if unreadable)."""
    try:
        fd = os.open(Path(run_dir) / LOCK_FILE, os.O_RDONLY | os.O_NOFOLLOW)
        with os.fdopen(fd, "rb") as f:
            text = f.read(1 << 16).decode(errors="replace")
    except OSError:
        return {}
    pid, _, command = text.partition("\n")
    try:
        return {"pid": int(pid), "command": command.strip()}
    except ValueError:
        return {}


class RunLock:
    """Exclusive, non-blocking lock on a run folder; use as a context manager."""

    def __init__(self, run_dir: Path, command: str = ""):
        self.run_dir = Path(run_dir)
        self.command = command
        self._fd: int | None = None

    def acquire(self) -> RunLock:
        if self._fd is not None:  # already ours (taken while the folder was prepared)
            return self
        path = self.run_dir / LOCK_FILE
        try:
            fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW, 0o600)
        except OSError as exc:
            if exc.errno == errno.ELOOP or path.is_symlink():
                raise ForcerlError(f"{path}: is a symbolic link; forcerl opens no file of a "
                                   "run folder through a link, remove it") from None
            raise ForcerlError(f"{path}: cannot create the run lock: {exc.strerror}") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            os.close(fd)
            if exc.errno not in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                raise ForcerlError(f"{path}: cannot lock the run: {exc.strerror}") from None
            h = read_holder(self.run_dir)
            who = (f"process {h['pid']} ({h['command'] or 'unknown command'})" if h
                   else "another process")
            raise RunLockedError(f"{self.run_dir}: in use by {who}; one writer per run, "
                                 "wait for it to finish or stop it") from None
        # ours now: a record left by a dead holder is overwritten
        record = f"{os.getpid()}\n{self.command}\n".encode(errors="replace")
        try:
            os.ftruncate(fd, 0)
            os.pwrite(fd, record, 0)
        except OSError as exc:
            os.close(fd)
            raise ForcerlError(f"{path}: cannot write the run lock: {exc.strerror}") from None
        self._fd = fd
        sweep_stale_temporaries(self.run_dir)
        return self

    def release(self) -> None:
        if self._fd is None:
            return
        fd, self._fd = self._fd, None
        with contextlib.suppress(OSError):
            os.ftruncate(fd, 0)  # no stale record once released
        with contextlib.suppress(OSError):
            fcntl.flock(fd, fcntl.LOCK_UN)
        os.close(fd)

    def __enter__(self) -> RunLock:
        return self.acquire()

    def __exit__(self, *exc: object) -> None:
        self.release()
