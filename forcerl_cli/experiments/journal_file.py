"""Optuna's journal file (``--storage journal:FILE``), checked before Optuna reads it.

Optuna replays the whole file into memory when it opens it and again as it goes.  Random
bytes there were a ``UnicodeDecodeError`` traceback, and a record torn by a writer killed
while appending was worse: Optuna skips an incomplete last line, but the next append lands
behind it, and from then on every open of the study fails with a bare JSON error.
``checked_backend`` looks at the file first, under Optuna's own journal lock (so a live
writer's append is never taken for a torn one), and refuses, naming the file:

- a file with no record at all that parses: not a journal;
- an incomplete last record: say so, and how to recover (cut it off: the study loses that
  one last change), before anything is appended behind it;
- a damaged record elsewhere: the line.

A record that goes bad later, while the study runs, is the same one line
(``DatabaseError``), not a traceback.
"""

from __future__ import annotations

import json
from collections.abc import Generator
from pathlib import Path
from typing import Any

from forcerl_cli.errors import DatabaseError


def _problem(path: Path, data: bytes) -> str | None:
    """Why ``data`` (the journal's bytes) cannot be opened as a journal (None: it can)."""
    if not data:
        return None
    lines = data.split(b"\n")
    tail = lines.pop()  # after the last newline: b"" when the file ends a record
    good = 0
    for number, line in enumerate(lines, start=1):
        try:
            record = json.loads(line)
            if not isinstance(record, dict) or "op_code" not in record:
                raise ValueError("not an Optuna journal record")
        except ValueError:  # JSONDecodeError and UnicodeDecodeError
            if good == 0:
                return f"{path} is not an Optuna journal file (line {number} is not a JSON " \
                       "record); give a journal that forcerl or Optuna wrote, or a new path"
            return f"{path}: line {number} is not a valid journal record (the file is " \
                   "damaged); restore it from a copy, or start a new study on a new path"
        good += 1
    if tail:
        if good == 0:
            try:
                json.loads(tail)
            except ValueError:
                return f"{path} is not an Optuna journal file (no JSON record); give a " \
                       "journal that forcerl or Optuna wrote, or a new path"
        keep = len(data) - len(tail)
        return (f"{path}: its last record is incomplete (a writer was killed while "
                f"appending it); to recover, cut it off with `truncate -s {keep} {path}` "
                "(the study loses only that last change; copy the file first)")
    return None


def check_journal(path: Path, lock: Any = None) -> None:
    """Refuse ``path`` if it is not a whole Optuna journal (see the module docstring);
    under ``lock`` (Optuna's journal file lock) when given."""
    from contextlib import nullcontext

    from optuna.storages.journal._file import get_lock_file

    try:
        with get_lock_file(lock) if lock is not None else nullcontext():
            data = path.read_bytes()
    except FileNotFoundError:
        return
    except OSError as exc:
        raise DatabaseError(f"storage journal:{path}: cannot read it: "
                            f"{exc.strerror or exc}", field="storage") from None
    problem = _problem(path, data)
    if problem is not None:
        raise DatabaseError(f"storage journal:{problem}", field="storage")


def checked_backend(path: Path) -> Any:
    """Optuna's ``JournalFileBackend`` on ``path``, checked first (``check_journal``), whose
    later reads say a damaged record in one line (``DatabaseError``)."""
    from optuna.storages.journal import JournalFileBackend

    class CheckedJournalFileBackend(JournalFileBackend):  # type: ignore[misc]
        def read_logs(self, log_number_from: int) -> Generator[dict[str, Any], None, None]:
            try:
                yield from super().read_logs(log_number_from)
            except ValueError as exc:  # JSONDecodeError, UnicodeDecodeError, Optuna's own
                raise DatabaseError(f"storage journal:{path}: a record cannot be read "
                                    f"({exc}); the file is damaged", field="storage") from None

    path = Path(path)
    backend = CheckedJournalFileBackend(str(path))
    check_journal(path, backend._lock)
    return backend
