"""The options every test simulation shares, checked once (``docs/model.md``, section
"Evaluation protocol"): its horizon, how often the policy chooses, the hand-over force and
the starts, given or drawn."""

from __future__ import annotations

import numpy as np

from forcerl_cli.config import ExperimentConfig
from forcerl_cli.errors import EvaluationError
from forcerl_cli.evaluation.starts import check_start
from forcerl_cli.sim.compiled import evaluation_starts


def horizon(cfg: ExperimentConfig, duration: float | None, lookup: str | None,
            hold_force: float | None) -> tuple[int, str]:
    """(substeps to simulate, lookup): ``duration`` [s] (default ``evaluation.duration``)
    and ``lookup`` (default ``evaluation.lookup``) checked, and ``hold_force`` [N] within
    ``(0, evaluation.hold_force_limit]`` when given."""
    ev = cfg.evaluation
    duration = ev.duration if duration is None else duration
    lookup = ev.lookup if lookup is None else lookup
    if lookup not in ("step", "substep"):
        raise EvaluationError(f"lookup = {lookup!r}: must be step or substep")
    if not duration > 0:
        raise EvaluationError(f"duration = {duration!r}: must be > 0 [s]")
    if hold_force is not None and not 0 < hold_force <= ev.hold_force_limit:
        raise EvaluationError(f"hold_force = {hold_force!r}: must be in (0, "
                              f"evaluation.hold_force_limit = {ev.hold_force_limit:g}] [N]")
    return round(duration / cfg.simulation.dt), lookup


def chosen_starts(cfg: ExperimentConfig, starts: np.ndarray | None, n_starts: int | None
                ) -> tuple[np.ndarray, int | None]:
    """(starts, shape (n, 2) [rad], each outside the wall; the evaluation seed they were
    drawn with, None for given ``starts``): default ``n_starts`` (``evaluation.starts``)
    random starts."""
    ev = cfg.evaluation
    seed: int | None = None
    if starts is None:
        seed = ev.seed
        starts = evaluation_starts(cfg, ev.starts if n_starts is None else n_starts)
    starts = np.asarray(starts, dtype=np.float64).reshape(-1, 2)
    for q1, q2 in starts:
        check_start(cfg, (float(q1), float(q2)))
    return starts, seed
