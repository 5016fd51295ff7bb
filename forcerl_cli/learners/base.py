"""The learner seam: what the one training loop (``runs.training``) asks of every learner.

A learner trains episodes and reports them as ``Chunk`` rows (``layouts.EPISODES``); it
saves and loads its own files in a run folder and measures its greedy policy.  It never
writes run.json, the CSVs or the lock: the run folder (``runs.folder``) owns those.
``train`` pushes each chunk to ``take`` and stops as soon as ``take`` returns False (the
loop's verdict: episode budget reached, a signal, a failed sink), so a learner whose
library drives its own loop (SB3's ``learn``) fits as well as a generator of chunks.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from forcerl_cli.config import ExperimentConfig
from forcerl_cli.sim.layouts import EPISODE_COLUMNS


@dataclass(frozen=True, slots=True)
class Chunk:
    """Episodes just trained, as ``episodes.csv`` columns, and the wall time they took.

    ``steps`` and ``state`` are what the trace and Rerun sinks read (the table's
    ``learning.TrainingChunk`` and ``AgentState``); None for a learner without a step log.
    """

    episodes: dict[str, np.ndarray]
    seconds: float
    steps: Any = None
    state: Any = None

    @property
    def n(self) -> int:
        return len(self.episodes["episode"])


class Learner(Protocol):
    """A tabular Q-learner, an SB3 agent, or the learners to come."""

    cfg: ExperimentConfig

    @property
    def episodes_done(self) -> int: ...

    @property
    def substeps(self) -> int: ...

    @property
    def env_steps(self) -> int: ...

    @property
    def filtered(self) -> tuple[float, float]:
        """The light and heavy filtered reward after the last episode."""
        ...

    def start(self, folder: Path) -> None:
        """Before training into ``folder`` (build or reload what ``train`` needs)."""
        ...

    def train(self, n: int, take: Callable[[Chunk], bool], every: int | None) -> None:
        """Train up to ``n`` episodes, each chunk to ``take``; a chunk ends at every
        multiple of ``every`` episodes (the evaluation points)."""
        ...

    def save(self, folder: Path) -> dict[str, Any]:
        """Write the learner's files atomically; return the run.json fields naming them."""
        ...

    def greedy_successes(self, n_starts: int | None) -> tuple[int, int]:
        """Successes of the greedy policy on the first ``n_starts`` evaluation starts."""
        ...

    def note_evaluation(self, row: dict[str, Any]) -> None:
        """An evaluation point for the learner's own log (SB3's logger)."""
        ...


class EpisodeFilter:
    """The learning curve's two filters, ``f <- r lam + f (1 - lam)``, light and heavy
    (``episodes.filter_lambda``, ``filter_lambda_heavy``), for learners that compute them
    in Python (the compiled table loop computes the same in its kernel)."""

    def __init__(self, cfg: ExperimentConfig, filtered: float = 0.0, heavy: float = 0.0):
        self.lam, self.lam_h = cfg.episodes.filter_lambda, cfg.episodes.filter_lambda_heavy
        self.filtered, self.heavy = filtered, heavy

    def add(self, r: float) -> tuple[float, float]:
        self.filtered = r * self.lam + self.filtered * (1 - self.lam)
        self.heavy = r * self.lam_h + self.heavy * (1 - self.lam_h)
        return self.filtered, self.heavy


_INT_COLUMNS = ("episode", "steps", "success")


def episode_rows(rows: Sequence[tuple[float, ...]]) -> dict[str, np.ndarray]:
    """Row tuples in ``EPISODE_COLUMNS`` order as ``episodes.csv`` columns."""
    arr = np.array(rows, dtype=np.float64).reshape(-1, len(EPISODE_COLUMNS))
    return {c: arr[:, i].astype(np.int64) if c in _INT_COLUMNS else arr[:, i]
            for i, c in enumerate(EPISODE_COLUMNS)}
