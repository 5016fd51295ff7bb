"""The one place that branches on ``learning.algorithm``: which learner trains a config, and
which learner a run folder holds."""

from __future__ import annotations

from pathlib import Path
from typing import Any, cast

from forcerl_cli.config import ExperimentConfig, is_spatial
from forcerl_cli.learners.base import Learner

TABLE = "q_learning"


def is_tabular(cfg: ExperimentConfig) -> bool:
    """The config trains a Q-table (``learning.algorithm: q_learning``), not an SB3 agent."""
    return cfg.learning.algorithm == TABLE


def learner_for(cfg: ExperimentConfig) -> Learner:
    """A new learner of ``cfg``'s algorithm, at episode 0 (a spatial experiment's table:
    ``learners.spatial_table``)."""
    if is_tabular(cfg) and is_spatial(cfg):
        from forcerl_cli.learners.spatial_table import SpatialTableLearner

        return cast(Learner, SpatialTableLearner(cast(Any, cfg)))
    if is_tabular(cfg):
        from forcerl_cli.learners.tabular import TabularLearner

        return TabularLearner(cfg)
    from forcerl_cli.learners.sb3 import SB3Learner

    return SB3Learner(cfg)


def open_learner(folder: Path, trust_pickles: bool = False) -> tuple[ExperimentConfig, Learner]:
    """The config and the learner saved in a run folder, checked (``qtable.load_run``,
    ``sb3_files.load_sb3_run``: an older SB3 run's pickles only with ``trust_pickles``); a
    folder with its config only starts at episode 0."""
    from forcerl_cli.learners import sb3_files

    if sb3_files.is_sb3_run(folder):
        from forcerl_cli.learners.sb3 import SB3Learner

        cfg, info = sb3_files.load_sb3_run(folder, trust_pickles)
        return cfg, SB3Learner(cfg, info, folder)
    from forcerl_cli.learners import spatial_table

    if spatial_table.is_spatial_run(folder):
        cfg, spatial = spatial_table.load_run(folder)
        return cfg, cast(Learner, spatial) if spatial is not None else learner_for(cfg)
    from forcerl_cli.learners.tabular import TabularLearner

    table = TabularLearner.load(folder)
    return table.cfg, table if is_tabular(table.cfg) else learner_for(table.cfg)


def greedy_result(learner: Learner, n_starts: int | None) -> Any:
    """The learner's greedy policy through the evaluation protocol on ``n_starts`` test
    starts (``evaluation.protocol.evaluate`` for the table, ``any_policy`` for SB3)."""
    cfg, known = learner.cfg, cast(Any, learner)  # the learner of this very branch
    if is_tabular(cfg) and is_spatial(cfg):
        from forcerl_cli.learners.spatial_table import greedy_evaluation

        return greedy_evaluation(known, n_starts)
    if is_tabular(cfg):
        from forcerl_cli.evaluation.protocol import evaluate, parse_policy

        return evaluate(cfg, parse_policy("greedy", cfg.control.n_actions),
                        guide=known.state.guide, n_starts=n_starts)
    return known.greedy_result(n_starts)  # SB3Learner: the planar or the spatial protocol
