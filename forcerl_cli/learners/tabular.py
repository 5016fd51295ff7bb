"""The tabular Q-learner behind the learner seam: ``rl.learning`` plus ``qtable.npz``.

Training is ``learning.train`` (the compiled loop, chunk by chunk); the checkpoint is
``qtable.npz`` (``learners.qtable``: Q, visits, guide, RNG state, fingerprint).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

from forcerl_cli.config import ExperimentConfig
from forcerl_cli.errors import ConfigError
from forcerl_cli.evaluation.during_training import next_eval
from forcerl_cli.learners import qtable
from forcerl_cli.learners.base import Chunk
from forcerl_cli.rl.learning import AgentState, train


class TabularLearner:
    """Q-learning on the discretised state table."""

    def __init__(self, cfg: ExperimentConfig, state: AgentState | None = None):
        if cfg.learning.reward != "furthest_x":
            raise ConfigError(f"learning.reward = {cfg.learning.reward!r}: the tabular "
                              "learner learns the thesis's reward only (furthest_x); choose "
                              "an SB3 learner for it (learning.algorithm dqn, ppo or a2c)")
        self.cfg = cfg
        self.state = state if state is not None else AgentState.new(cfg)
        self._probe: Any = None

    @classmethod
    def load(cls, folder: Path) -> TabularLearner:
        """The checkpoint of ``folder`` (a folder with only its config starts at episode 0)."""
        cfg, state = qtable.load_run_or_new(folder)
        return cls(cfg, state)

    @property
    def episodes_done(self) -> int:
        return self.state.episodes_done

    @property
    def substeps(self) -> int:
        return self.state.substeps

    @property
    def env_steps(self) -> int:
        return self.state.substeps // self.cfg.simulation.substeps_per_step

    @property
    def filtered(self) -> tuple[float, float]:
        return self.state.filtered, self.state.filtered_heavy

    def start(self, folder: Path) -> None:
        pass

    def train(self, n: int, take: Callable[[Chunk], bool], every: int | None) -> None:
        agent, target = self.state, self.state.episodes_done + n
        while agent.episodes_done < target:
            at = next_eval(agent.episodes_done, every)  # a chunk ends at each evaluation
            end = target if at is None else min(target, at)
            for chunk in train(self.cfg, agent, end - agent.episodes_done):
                if not take(Chunk(chunk.episodes, chunk.seconds, chunk, agent)):
                    return

    def save(self, folder: Path) -> dict[str, Any]:
        qtable.save_checkpoint(folder, self.cfg, self.state)
        return {}

    def greedy_successes(self, n_starts: int | None) -> tuple[int, int]:
        if self._probe is None:  # built at the first evaluation, inside the signal guard
            from forcerl_cli.evaluation.during_training import TableProbe

            self._probe = TableProbe(self.cfg, n_starts)
        return self._probe.successes(self.state.guide), len(self._probe.starts)

    def note_evaluation(self, row: dict[str, Any]) -> None:
        pass
