"""Run-folder files: atomic writes, new folders, run.json and the episodes CSV.

The run folder itself (its lock, status and every file it holds) is owned by
``runs.folder``; the Q-table checkpoint is ``learners.qtable``.  Every file is written to a
temporary name and renamed, so a crash leaves the previous version intact.  Everything
read back is checked (``checks``); an operating-system failure (disk full, read-only
folder, permissions) is one ``StorageError`` line naming the path and the cause.
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import shutil
import tempfile
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

from forcerl_cli.config import ExperimentConfig
from forcerl_cli.errors import CheckpointError, StorageError
from forcerl_cli.io import checks
from forcerl_cli.sim.layouts import EPISODE_COLUMNS, EPISODES

_UMASK = os.umask(0)
os.umask(_UMASK)
CONFIG_FILE, RUN_FILE, QTABLE_FILE, EPISODES_FILE, COMMAND_FILE = (
    "config.yaml", "run.json", "qtable.npz", "episodes.csv", "command.txt")


def os_error(path: Path | str, exc: OSError, doing: str = "cannot write") -> StorageError:
    """One line naming the path and the operating system's cause."""
    where = exc.filename if exc.filename is not None else path
    cause = exc.strerror or exc.__class__.__name__
    return StorageError(f"{where}: {doing}: {cause}")


@contextlib.contextmanager
def atomic_open(path: Path, mode: str = "wb") -> Iterator[Any]:
    """Open a temporary file beside ``path``; rename it over ``path`` only on success.

    The temporary name carries this process's PID (``.NAME.pid<PID>.<random>.tmp``), so
    only a provably dead writer's leftovers are ever swept (``lock.sweep_stale_temporaries``).
    """
    path = Path(path)
    if path.is_dir():
        raise StorageError(f"{path}: cannot write: it is a folder; give a file name")
    try:
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.pid{os.getpid()}.",
                                   suffix=".tmp")
    except OSError as exc:
        if not path.parent.is_dir():
            raise StorageError(f"{path}: cannot write: no such folder {path.parent}") from None
        raise _write_error(path, exc) from None
    try:
        os.chmod(tmp, 0o666 & ~_UMASK)
        with os.fdopen(fd, mode) as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException as exc:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        if isinstance(exc, OSError):
            raise _write_error(path, exc) from None
        raise


def _write_error(path: Path, exc: OSError) -> StorageError:
    """``os_error`` naming ``path`` itself, never its temporary file."""
    return StorageError(f"{path}: cannot write: {exc.strerror or exc.__class__.__name__}")


def write_text_atomic(path: Path, text: str) -> None:
    with atomic_open(path, "w") as f:
        f.write(text)


def now() -> str:
    """Local time as written into run files, e.g. 2026-12-12T08:18:36."""
    return time.strftime("%Y-%m-%dT%H:%M:%S")


def new_stamped_dir(base: Path, tag: str = "") -> Path:
    """Create ``base/<YYYYmmdd-HHMMSS><tag>`` (suffixed -2, -3, ... if taken) and return it."""
    base = Path(base)
    check_folder_name(base)
    try:
        base.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise os_error(base, exc, "cannot create the folder") from None
    stamp = time.strftime("%Y%m%d-%H%M%S") + tag
    for i in range(1, 1000):
        d = base / (stamp if i == 1 else f"{stamp}-{i}")
        try:
            d.mkdir()
            return d
        except FileExistsError:
            continue
        except OSError as exc:
            raise os_error(d, exc, "cannot create the folder") from None
    raise CheckpointError(f"{base}: cannot create a new folder for {stamp}")


def new_run_dir(cfg: ExperimentConfig, root: Path = Path("runs"),
                prepare: Callable[[Path], None] | None = None) -> Path:
    """Create ``root/<name>/<timestamp>-s<seed>`` (suffixed -2, -3, ... if taken).

    With ``prepare``, the folder is first filled under a hidden temporary name
    (``prepare(tmp)`` writes config and the episode-0 checkpoint) and then renamed: a run
    folder never exists without a checkpoint to resume from.
    """
    if prepare is None:
        return new_stamped_dir(Path(root) / cfg.name, f"-s{cfg.seed}")
    base = Path(root) / cfg.name
    check_folder_name(base)
    tmp = new_temp_dir(base)
    try:
        prepare(tmp)
        stamp = time.strftime("%Y%m%d-%H%M%S") + f"-s{cfg.seed}"
        for i in range(1, 1000):
            d = base / (stamp if i == 1 else f"{stamp}-{i}")
            if _renamed_to_new(tmp, d):
                return d
        raise CheckpointError(f"{base}: cannot create a new folder for {stamp}")
    except BaseException as exc:
        shutil.rmtree(tmp, ignore_errors=True)
        if isinstance(exc, OSError):
            raise StorageError(f"{base}: cannot create the run folder: "
                               f"{exc.strerror or exc.__class__.__name__}") from None
        raise


def new_temp_dir(base: Path) -> Path:
    """A hidden temporary folder in ``base`` (created if missing; the temporaries of dead
    writers there are removed first), named for this process, with the umask's mode."""
    from forcerl_cli.io.lock import sweep_stale_temporaries

    try:
        base.mkdir(parents=True, exist_ok=True)
        sweep_stale_temporaries(base)
        tmp = Path(tempfile.mkdtemp(dir=base, prefix=f".new.pid{os.getpid()}.", suffix=".tmp"))
        os.chmod(tmp, 0o777 & ~_UMASK)
    except OSError as exc:
        raise os_error(base, exc, "cannot create the folder") from None
    return tmp


def _renamed_to_new(tmp: Path, d: Path) -> bool:
    """Rename the folder ``tmp`` to ``d`` if no one else holds that name, else False.

    The name is claimed first by creating it (``mkdir`` is atomic: of two runs started in
    the same second, one gets it); renaming a folder over its own empty claim is atomic too.
    A name taken in between (by a writer that renames without claiming) is given up."""
    try:
        d.mkdir()
    except FileExistsError:
        return False
    try:
        os.rename(tmp, d)
    except OSError as exc:
        if exc.errno in (errno.EEXIST, errno.ENOTEMPTY):
            return False  # not ours any more: leave it to its owner
        with contextlib.suppress(OSError):
            d.rmdir()
        raise
    return True


def check_folder_name(path: Path) -> None:
    """Refuse control characters in a folder path given on the command line."""
    text = str(path)
    if any(ord(c) < 32 or ord(c) == 127 for c in text):
        raise StorageError(f"{text!r}: control characters are not allowed in a path")


def append_text(path: Path, text: str, header: str = "") -> None:
    """Append ``text`` to ``path`` (``header`` first when the file is new or empty), never
    through a symbolic link (``O_NOFOLLOW``: a link planted in a run folder cannot make
    forcerl write its target).  A failed append (disk full) is cut back to where it began,
    and a file it created is removed: no half row, no file without its header."""
    path = Path(path)
    try:
        fd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT | os.O_NOFOLLOW, 0o666)
    except OSError as exc:
        if exc.errno == errno.ELOOP or path.is_symlink():
            raise StorageError(f"{path}: is a symbolic link; forcerl writes no file of a "
                               "run folder through a link, replace it by the file") from None
        raise os_error(path, exc) from None
    try:
        start = os.fstat(fd).st_size
        data = ((header if start == 0 else "") + text).encode()
        try:
            view = memoryview(data)
            while view:
                view = view[os.write(fd, view):]
        except OSError:
            with contextlib.suppress(OSError):
                os.ftruncate(fd, start)
            if start == 0:
                with contextlib.suppress(OSError):
                    path.unlink()
            raise
    except OSError as exc:
        raise os_error(path, exc) from None
    finally:
        os.close(fd)


def append_command(run_dir: Path, command: str) -> None:
    """Add ``command`` to ``command.txt``."""
    append_text(Path(run_dir) / COMMAND_FILE, command + "\n")


# -- metadata and metrics -------------------------------------------------------------------
def write_run_json(run_dir: Path, info: dict[str, Any]) -> None:
    write_text_atomic(Path(run_dir) / RUN_FILE, json.dumps(info, indent=2) + "\n")


def overwrite_run_json(run_dir: Path, info: dict[str, Any]) -> None:
    """run.json rewritten in place, for when the atomic write has no room (a full disk):
    the file's own blocks hold its new text, so a failed run can still say so."""
    path = Path(run_dir) / RUN_FILE
    data = (json.dumps(info, indent=2) + "\n").encode()
    try:
        fd = os.open(path, os.O_WRONLY | os.O_NOFOLLOW)
    except OSError as exc:
        raise os_error(path, exc) from None
    try:
        os.pwrite(fd, data, 0)
        os.ftruncate(fd, len(data))
        os.fsync(fd)
    except OSError as exc:
        raise os_error(path, exc) from None
    finally:
        os.close(fd)


def read_run_json(run_dir: Path) -> dict[str, Any]:
    path = Path(run_dir) / RUN_FILE
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise CheckpointError(f"{run_dir}: not a forcerl run folder (no {RUN_FILE})") from None
    except OSError as exc:
        raise os_error(path, exc, "cannot read") from None
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError:
        raise CheckpointError(f"{path}: corrupt run file (not UTF-8)") from None
    return checks.check_run_info(path, checks.parse_json(path, text))


def append_episodes(run_dir: Path, episodes: dict[str, np.ndarray]) -> None:
    """Append episode rows to ``episodes.csv`` (header written on creation).  A failed
    append (disk full) is cut back to where it began, so no half row is left."""
    cols = [episodes[c] for c in EPISODE_COLUMNS]
    append_text(Path(run_dir) / EPISODES_FILE,
                "".join(EPISODES.csv_line(row) + "\n" for row in zip(*cols, strict=True)),
                header=EPISODES.csv_header + "\n")


def count_episode_rows(run_dir: Path) -> int:
    """Rows of ``episodes.csv`` after its header (0 without the file)."""
    path = Path(run_dir) / EPISODES_FILE
    try:
        with path.open("rb") as f:
            n = sum(chunk.count(b"\n") for chunk in iter(lambda: f.read(1 << 20), b""))
    except FileNotFoundError:
        return 0
    except OSError as exc:
        raise os_error(path, exc, "cannot read") from None
    return max(n - 1, 0)


def check_episode_rows(run_dir: Path, episodes_done: int) -> None:
    """``episodes.csv`` agrees with a checkpoint at ``episodes_done``: at least that many
    rows, and those rows, with the header, pass ``checks.check_episodes`` (rows past it,
    left by a killed writer, are dropped by ``truncate_episodes``)."""
    rows = count_episode_rows(run_dir)
    if rows < episodes_done:
        raise CheckpointError(f"{Path(run_dir) / EPISODES_FILE}: {rows} episode rows, but the "
                              f"checkpoint has episodes_done = {episodes_done}")
    read_episodes(run_dir, episodes_done)


def truncate_episodes(run_dir: Path, episodes_done: int) -> None:
    """Drop rows past ``episodes_done`` (left by a run killed before its checkpoint)."""
    path = Path(run_dir) / EPISODES_FILE
    if not path.exists():
        return
    try:
        lines = path.read_bytes().decode("ascii", "replace").splitlines(keepends=True)
    except OSError as exc:
        raise os_error(path, exc, "cannot read") from None
    if len(lines) - 1 > episodes_done:
        write_text_atomic(path, "".join(lines[: episodes_done + 1]))


def read_episodes(run_dir: Path, episodes_done: int | None = None) -> dict[str, np.ndarray]:
    """``episodes.csv`` as columns, checked (``checks.check_episodes``); with
    ``episodes_done``, the first that many rows (a consistent snapshot of a training run:
    rows past the last checkpoint are not part of it)."""
    path = Path(run_dir) / EPISODES_FILE
    if not path.exists():
        return {c: np.zeros(0) for c in EPISODE_COLUMNS}
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise os_error(path, exc, "cannot read") from None
    try:
        lines = raw.decode("ascii").splitlines()
    except UnicodeDecodeError:
        raise CheckpointError(f"{path}: not a forcerl episodes file (not ASCII)") from None
    if not lines:
        return {c: np.zeros(0) for c in EPISODE_COLUMNS}
    body = lines[1:] if episodes_done is None else lines[1:episodes_done + 1]
    try:
        data = np.array([[float(v) for v in line.split(",")] for line in body],
                        dtype=np.float64).reshape(len(body), -1) if body else \
            np.zeros((0, len(EPISODE_COLUMNS)))
    except ValueError as exc:
        raise CheckpointError(f"{path}: malformed row ({str(exc)[:80]})") from None
    checks.check_episodes(path, lines[0], data, EPISODE_COLUMNS)
    return {c: data[:, i] for i, c in enumerate(EPISODE_COLUMNS)}
