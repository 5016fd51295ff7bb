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

from forcerl_cli.io.storage import append_text, write_text_atomic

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


def read_evaluations(run_dir: Path) -> dict[str, np.ndarray]:
    """``evaluations.csv`` as columns (empty columns without the file)."""
    path = Path(run_dir) / EVALUATIONS_FILE
    if not path.exists() or path.stat().st_size == 0:
        return {c: np.zeros(0) for c in EVAL_COLUMNS}
    data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    return {c: data[:, i] for i, c in enumerate(EVAL_COLUMNS)}


def truncate_evaluations(run_dir: Path, episodes_done: int) -> None:
    """Drop rows evaluated after ``episodes_done`` (a run killed before its checkpoint)."""
    path = Path(run_dir) / EVALUATIONS_FILE
    if not path.exists():
        return
    lines = path.read_text().splitlines(keepends=True)
    keep = lines[:1] + [ln for ln in lines[1:] if int(ln.split(",", 1)[0]) <= episodes_done]
    if len(keep) != len(lines):
        write_text_atomic(path, "".join(keep))
