"""``evaluations.csv``: the greedy evaluation during training, one row per evaluation.

Columns (``EVAL_COLUMNS``): the episode after which the policy was evaluated, the
environment (learning) steps taken by then, the training wall time by then [s] (carried
across ``forcerl resume``), the success rate on the evaluation starts, its 95 % Wilson
interval, the successes and the number of starts.  Appended after each checkpoint; a resume
first drops rows past the checkpoint's episode (left by a killed run).
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np

from forcerl_cli.errors import CheckpointError
from forcerl_cli.io.storage import append_text, os_error, write_text_atomic

EVALUATIONS_FILE = "evaluations.csv"
EVAL_COLUMNS = ("episode", "env_steps", "wall_seconds", "success_rate", "ci_low", "ci_high",
                "successes", "n_starts")


def _line(row: dict[str, Any]) -> str:
    return (f"{int(row['episode'])},{int(row['env_steps'])},{float(row['wall_seconds']):.4f},"
            f"{float(row['success_rate'])!r},{float(row['ci_low'])!r},{float(row['ci_high'])!r},"
            f"{int(row['successes'])},{int(row['n_starts'])}\n")


def append_evaluations(run_dir: Path, rows: Iterable[dict[str, Any]]) -> None:
    """Append rows (dicts with ``EVAL_COLUMNS``) to ``evaluations.csv``."""
    rows = list(rows)
    if not rows:
        return
    append_text(Path(run_dir) / EVALUATIONS_FILE, "".join(_line(row) for row in rows),
                header=",".join(EVAL_COLUMNS) + "\n")


def read_evaluations(run_dir: Path, episodes_done: int | None = None
                     ) -> dict[str, np.ndarray]:
    """``evaluations.csv`` as columns (empty columns without the file), checked: its header,
    numbers only, finite, ``EVAL_COLUMNS`` columns, episodes >= 1 in order, rates in [0, 1],
    successes within the starts; anything else is one ``CheckpointError`` line.  With
    ``episodes_done``, the rows of that checkpoint: rows past it (left by a killed writer,
    the last one maybe torn) are not part of it."""
    path = Path(run_dir) / EVALUATIONS_FILE
    return _read(path, episodes_done)[0]


def _read(path: Path, until: int | None) -> tuple[dict[str, np.ndarray], list[str]]:
    """The checked columns and the file's lines (with their ends)."""
    if not path.exists():
        return {c: np.zeros(0) for c in EVAL_COLUMNS}, []
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise os_error(path, exc, "cannot read") from None
    try:
        lines = raw.decode("ascii").splitlines(keepends=True)
    except UnicodeDecodeError:
        raise CheckpointError(f"{path}: not a forcerl evaluations file (not ASCII)") from None
    if not lines:
        return {c: np.zeros(0) for c in EVAL_COLUMNS}, lines
    if lines[0].strip() != ",".join(EVAL_COLUMNS):
        raise CheckpointError(f"{path}: header {lines[0].strip()[:80]!r} is not "
                              f"{','.join(EVAL_COLUMNS)!r}")
    body = lines[1:]
    n = len(body) if until is None else next(
        (i for i, ln in enumerate(body) if not _at_most(ln, until)), len(body))
    for i, line in enumerate(body[n:], n):  # past the checkpoint: dropped, never read
        torn = i == len(body) - 1 and not line.endswith("\n")
        if not (torn or _at_most(line, None, until)):
            raise CheckpointError(f"{path}: row {i + 2} is malformed")
    data = np.zeros((n, len(EVAL_COLUMNS)))
    for i, line in enumerate(body[:n]):
        values = line.strip().split(",")
        if len(values) != len(EVAL_COLUMNS):
            raise CheckpointError(f"{path}: row {i + 2} has {len(values)} columns, expected "
                                  f"{len(EVAL_COLUMNS)}")
        try:
            data[i] = [float(v) for v in values]
        except ValueError as exc:
            raise CheckpointError(f"{path}: row {i + 2} is malformed ({str(exc)[:80]})"
                                  ) from None
    _check_rows(path, data)
    return {c: data[:, i] for i, c in enumerate(EVAL_COLUMNS)}, lines


def _at_most(line: str, most: int | None, above: int | None = None) -> bool:
    """The row's episode is an integer <= ``most`` (or > ``above``)."""
    try:
        episode = int(line.split(",", 1)[0])
    except ValueError:
        return False
    return episode <= most if most is not None else episode > (above or 0)


def _check_rows(path: Path, data: np.ndarray) -> None:
    if not np.isfinite(data).all():
        bad = int(np.argmax(~np.isfinite(data).all(axis=1)))
        raise CheckpointError(f"{path}: row {bad + 2} holds a non-finite value (NaN or "
                              "infinity)")
    c = {name: data[:, i] for i, name in enumerate(EVAL_COLUMNS)}
    ints = ("episode", "env_steps", "successes", "n_starts")
    problems = [
        (np.any(c[k] != np.round(c[k])), f"{k} holds a non-integer") for k in ints] + [
        (np.any(data < 0), "holds a negative value"),
        (np.any(c["episode"] < 1), "episode must be >= 1"),
        (np.any(np.diff(c["episode"]) < 0), "episodes must be in order"),
        (np.any(c["successes"] > c["n_starts"]), "successes exceed n_starts"),
        (np.any(np.stack([c["success_rate"], c["ci_low"], c["ci_high"]]) > 1),
         "rates must lie in [0, 1]"),
    ]
    for bad, what in problems:
        if bad:
            raise CheckpointError(f"{path}: {what}")


def truncate_evaluations(run_dir: Path, episodes_done: int) -> None:
    """Drop rows evaluated after ``episodes_done`` (a run killed before its checkpoint);
    the rows kept are checked first (``read_evaluations``)."""
    path = Path(run_dir) / EVALUATIONS_FILE
    cols, lines = _read(path, episodes_done)
    keep = len(cols["episode"])
    if lines and keep < len(lines) - 1:
        write_text_atomic(path, "".join(lines[:1 + keep]))
