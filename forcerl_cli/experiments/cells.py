"""Cells: one seed group trained in rungs and scored by its greedy success after each rung.

A sweep trial (``sweep``) and a distributed study cell (``study_workers``) both call
``train_in_rungs``: it trains one run per seed into a seed-group folder (the layout of
``groups``: ``group.json`` and ``s<seed>/``, so ``forcerl evaluate`` and ``forcerl resume``
work on it), in rungs of ``rung`` episodes.  Each run stays open (``runs.folder``) and its
learner in memory from rung to rung: a table keeps its agent state and random stream, so a
table trained in rungs is bit for bit the one trained in one go, and an SB3 agent continues
its model, counters and replay buffer.  After each rung every seed's
greedy policy is tested on ``rung_starts`` evaluation starts (the last rung on
``evaluation.starts``) and ``on_rung`` sees the mean success; it may stop the cell early
(pruning).  Everything runs in the calling process: the caller owns the parallelism.
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from forcerl_cli.config import ExperimentConfig
from forcerl_cli.errors import SimulationError

RUNGS_FILE = "rungs.csv"
THRESHOLD = 0.95


class StopCellError(Exception):
    """Raised by an ``on_rung`` callback to stop a cell after the current rung."""


@dataclass
class CellResult:
    """What a cell measured."""

    folder: Path
    seeds: list[int]
    episodes: list[int] = field(default_factory=list)
    """episodes done at the end of each rung"""
    success: list[list[float]] = field(default_factory=list)
    """per rung, the greedy success rate of every seed"""
    n_starts: list[int] = field(default_factory=list)
    train_seconds: float = 0.0
    eval_seconds: float = 0.0
    stopped: bool = False
    """True when ``on_rung`` stopped the cell before its last rung"""
    error: str | None = None
    """a numerical failure (the config is unusable), else None"""

    @property
    def mean_success(self) -> float:
        """Mean over seeds of the greedy success after the last rung (0 after a failure)."""
        return sum(self.success[-1]) / len(self.seeds) if self.success else 0.0

    def episodes_to(self, threshold: float = THRESHOLD) -> int | None:
        """The first rung's episodes whose mean greedy success reaches ``threshold``."""
        for ep, rates in zip(self.episodes, self.success, strict=True):
            if sum(rates) / len(rates) >= threshold - 1e-12:
                return ep
        return None

    def summary(self) -> dict[str, Any]:
        return {"folder": str(self.folder), "seeds": self.seeds,
                "mean_success": self.mean_success,
                "success_per_seed": self.success[-1] if self.success else [],
                "episodes_done": self.episodes[-1] if self.episodes else 0,
                "episodes_to_95": self.episodes_to(), "stopped": self.stopped,
                "error": self.error, "train_seconds": round(self.train_seconds, 4),
                "eval_seconds": round(self.eval_seconds, 4)}


def rung_ends(episodes: int, rung: int | None) -> list[int]:
    """Episodes done after each rung: rung, 2 rung, ..., episodes (the last may be short)."""
    if not rung or rung >= episodes:
        return [episodes]
    ends = list(range(rung, episodes, rung))
    return ends + [episodes]


def _write_rungs(folder: Path, result: CellResult) -> None:
    from forcerl_cli.io import storage

    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["episodes", "n_starts", "mean_success", *[f"s{s}" for s in result.seeds]])
    for ep, n, rates in zip(result.episodes, result.n_starts, result.success, strict=True):
        w.writerow([ep, n, f"{sum(rates) / len(rates):.6f}", *[f"{r:.6f}" for r in rates]])
    storage.write_text_atomic(folder / RUNGS_FILE, buf.getvalue())


def train_in_rungs(cfg: ExperimentConfig, seeds: list[int], folder: Path, *,
                   rung: int | None = None, rung_starts: int | None = None,
                   on_rung: Callable[[int, float, bool], None] | None = None,
                   extra: dict[str, Any] | None = None, command: str = "") -> CellResult:
    """Train ``cfg`` for ``cfg.episodes.count`` episodes per seed into ``folder`` (see the
    module docstring).  ``on_rung(episodes_done, mean_success, last)`` may raise
    ``StopCellError``.  ``command`` goes into each run's ``command.txt``."""
    import contextlib
    import time

    from forcerl_cli.evaluation.protocol import eval_name, parse_policy, write_evaluation
    from forcerl_cli.io import resources
    from forcerl_cli.learners.select import greedy_result, learner_for
    from forcerl_cli.runs.folder import RunFolder, RunStatus
    from forcerl_cli.runs.groups import SeedGroup
    from forcerl_cli.runs.training import train_run

    total = cfg.episodes.count
    resources.check_runs(cfg, total, len(seeds), folder, f"training {cfg.name} "
                         f"({len(seeds)} seeds in {folder})")
    group = SeedGroup.create(Path(folder).parent, cfg, seeds, total, command,
                             folder=Path(folder), plan_runs=False, extra=extra)
    policy = parse_policy("greedy", cfg.control.n_actions)
    result = CellResult(Path(folder), list(seeds))
    ends = rung_ends(total, rung)
    train_secs: dict[int, float] = {}
    with contextlib.ExitStack() as stack:
        runs = []
        for seed, path in zip(seeds, group.runs, strict=True):
            c = group.config(seed)
            runs.append(stack.enter_context(RunFolder.create_at(
                path, c, command=command, learner=learner_for(c))))
        for i, end in enumerate(ends):
            last = i == len(ends) - 1
            n_starts = cfg.evaluation.starts if last or not rung_starts else \
                min(rung_starts, cfg.evaluation.starts)
            rates = []
            for run in runs:
                c, learner = run.cfg, run.learner
                try:
                    s = train_run(run, learner, end - learner.episodes_done,
                                  checkpoint_seconds=math.inf)
                except SimulationError as exc:
                    result.error = str(exc)
                    _write_rungs(Path(folder), result)
                    return result
                if s.status == RunStatus.INTERRUPTED:  # Ctrl-C: checkpointed; stop here
                    raise KeyboardInterrupt
                train_secs[c.seed] = s.train_seconds
                result.train_seconds = sum(train_secs.values())
                t0 = time.perf_counter()
                r = greedy_result(learner, n_starts)
                result.eval_seconds += time.perf_counter() - t0
                rates.append(r.success_rate)
                if last:
                    write_evaluation(run.path / "eval" / eval_name(policy, lookup=r.lookup),
                                     [r], {"run_dir": str(run.path), "seed": c.seed,
                                           "episodes_done": learner.episodes_done})
            result.episodes.append(end)
            result.success.append(rates)
            result.n_starts.append(n_starts)
            _write_rungs(Path(folder), result)
            if on_rung is not None:
                try:
                    on_rung(end, sum(rates) / len(rates), last)
                except StopCellError:
                    result.stopped = not last
                    return result
    return result
