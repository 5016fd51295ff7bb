"""Stable-Baselines3 agents behind the learner seam: DQN, PPO and A2C on ``envs.WallPushEnv``;
on a spatial experiment's ``envs.spatial.SpatialEnv`` also SAC and TD3 (continuous actions).

The same run folder as a table's (``runs.folder``), with the SB3 agent in place of
``qtable.npz``:

=====================  ===========================================================
sb3_checkpoint.npz     the agent as plain arrays, no pickle (``sb3_checkpoint``):
                       weights, optimizer state, counters, random generators and
                       DQN's replay buffer; the rest is rebuilt from config.yaml
episodes.csv           one row per training episode, the table's columns (epsilon:
                       DQN's exploration rate; 0 for PPO, A2C, SAC and TD3, which
                       explore by their own noise)
tensorboard/           with ``sb3.tensorboard: true``: SB3's TensorBoard log, one run
                       ``<ALGO>_1`` that ``resume`` continues (same folder, env-step axis)
=====================  ===========================================================

An older forcerl wrote ``model.zip`` and ``replay_buffer.pkl`` (pickles) instead; they are
opened only with ``--trust-pickles`` (``sb3_files``), and a resume converts the run.

**Logging.** ``sb3.verbose`` (0, 1, 2) is SB3's: its training table and messages go to
stderr, beside the progress bar, so stdout keeps the summary (and ``--json``) alone.  The
logger (table and TensorBoard) gets SB3's keys (``rollout/ep_rew_mean`` from a
``VecMonitor``, ``train/loss``, ...) and forcerl's: ``rollout/filtered_reward`` (the
learning curve's filter), ``rollout/success_rate`` (the last 100 training episodes) and, at
each evaluation during training, ``eval/success_rate`` with its Wilson interval
(``eval/ci_low``, ``eval/ci_high``) and ``eval/episode``.

**Budgets** stay in episodes: ``learn`` gets an upper bound of env steps and the callback
stops it when the training loop says so (``take`` returns False).  The schedules (DQN's
``exploration_fraction``) span the run's planned budget, ``episodes.count`` x
``episodes.steps`` env steps counted from the run's first step, whatever ``-n`` a single
call has: ``learn(total_timesteps=...)`` is given what is left of that budget, and
``resume`` loads the model and the replay buffer and calls
``learn(reset_num_timesteps=False)``, so the step counter, the exploration schedule and the
buffer continue where they were.  A call that trains past the planned budget stretches
the schedules over its own, longer total.

**Determinism.** torch runs on one thread (``torch.set_num_threads(1)``) on the CPU, and
the model is seeded with the run's seed (Python, numpy, torch, the env starts), so the
same config and seed give the same weights, episodes and evaluations on one machine
(``tests/test_sb3.py``).  A resume continues the counters, the buffer and every random
stream (torch's, numpy's, Python's, the action space's, each env's) from the checkpoint, so
the same resume of the same folder gives the same result.  It is not bit-identical to one
longer run: SB3's ``learn`` drops the transition of the step its callback stops it at,
resets the envs when it starts again (a new start in place of the episode that was under
way in the other copies) and, for DQN, starts its train-frequency count afresh.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from forcerl_cli.config import ExperimentConfig, is_spatial
from forcerl_cli.errors import SimulationError
from forcerl_cli.learners import sb3_checkpoint
from forcerl_cli.learners.base import Chunk, EpisodeFilter, episode_rows
from forcerl_cli.learners.sb3_checkpoint import CHECKPOINT_FILE
from forcerl_cli.learners.sb3_files import load_model, remove_pickles
from forcerl_cli.learners.sb3_model import (
    make_env,
    new_model,
    sb3_output,
    spatial_act,
    substeps_per_step,
    tensorboard_dir,
)

__all__ = ["SB3Learner", "make_env", "new_model"]


class SB3Learner:
    """An SB3 model; created at ``start`` (new) or loaded from a checked run folder."""

    def __init__(self, cfg: ExperimentConfig, info: dict[str, Any] | None = None,
                 folder: Path | None = None):
        self.cfg, self.model = cfg, None
        info = info or {}
        self._done = int(info.get("episodes_done", 0))
        self._filter = EpisodeFilter(cfg, float(info.get("filtered", 0.0)),
                                     float(info.get("filtered_heavy", 0.0)))
        self._saved = folder  # the folder whose checkpoint start() loads
        self._pickles = info.get("format") == "pickle"  # an older run, converted at save
        self._info = info
        self._probe: Any = None
        self._recent: list[int] = []

    @property
    def episodes_done(self) -> int:
        return self._done

    @property
    def env_steps(self) -> int:
        return int(self.model.num_timesteps) if self.model is not None else 0

    @property
    def substeps(self) -> int:
        return self.env_steps * substeps_per_step(self.cfg)

    @property
    def filtered(self) -> tuple[float, float]:
        return self._filter.filtered, self._filter.heavy

    def start(self, folder: Path) -> None:
        if self.model is not None:
            return
        if self._saved is None:
            self.model = new_model(self.cfg, folder)
            return
        # a checkpoint restores the envs' streams; an older run's zip gets new ones
        seed = self.cfg.seed + (self._done if self._pickles else 0)
        with sb3_output():
            self.model = load_model(self._saved, self.cfg, self._info,
                                    env=make_env(self.cfg, seed), run_log=folder)
        # the folder it logs to now (an older run's zip holds the path of its first one)
        self.model.tensorboard_log = tensorboard_dir(self.cfg, folder)

    def train(self, n: int, take: Callable[[Chunk], bool], every: int | None) -> None:
        model, cfg = self.model, self.cfg
        now = int(model.num_timesteps)
        budget = n * cfg.episodes.steps  # an upper bound: the callback ends learn
        planned = cfg.episodes.count * cfg.episodes.steps - now  # what the schedules span
        try:
            with sb3_output():  # entered inside the progress bar: SB3's lines print above it
                # one TensorBoard run <ALGO>_1: a resume (counters kept) continues it
                model.learn(total_timesteps=max(budget, planned),
                            callback=_callback(self, take), reset_num_timesteps=now == 0,
                            progress_bar=False, tb_log_name=cfg.learning.algorithm.upper())
        finally:
            model.logger.close()

    def episodes_of_step(self, step: dict[str, Any], acc: np.ndarray) -> list[tuple]:
        """The rows of the episodes that ended at this env step (``acc``: each env's reward
        sum and step count so far)."""
        infos, dones, rewards = step["infos"], step["dones"], step["rewards"]
        eps = float(getattr(self.model, "exploration_rate", 0.0))
        bonus = self.cfg.learning.success_bonus
        rows = []
        for i, d in enumerate(dones):
            success = bool(infos[i].get("success", infos[i].get("is_success")))
            acc[i] += (rewards[i] - (bonus if success else 0.0), 1)
            if d:
                self._done += 1
                r = acc[i, 0] / acc[i, 1]
                rows.append((self._done, r, *self._filter.add(r), eps, acc[i, 1],
                             float(success)))
                self._recent = [*self._recent[-99:], int(success)]
                self.model.logger.record("rollout/filtered_reward", self._filter.filtered)
                self.model.logger.record("rollout/success_rate", float(np.mean(self._recent)))
                acc[i] = 0.0
            if infos[i].get("blown_up"):
                lower = "scene.contact_stiffness" if is_spatial(self.cfg) else "wall.stiffness"
                raise SimulationError(
                    f"the simulation blew up in episode {self._done + 1}: lower "
                    f"{lower} or simulation.dt (= {self.cfg.simulation.dt:g} s)")
        return rows

    def save(self, folder: Path) -> dict[str, Any]:
        if self.model is None:  # nothing trained yet: the checkpoint appears once it has
            return {}
        sb3_checkpoint.save(folder / CHECKPOINT_FILE, self.model, self.cfg,
                            episodes_done=self._done, filtered=self.filtered)
        if not self._pickles:
            return {}
        self._pickles = False  # converted: the checkpoint above replaces the pickles
        return remove_pickles(folder)

    def greedy_successes(self, n_starts: int | None) -> tuple[int, int]:
        if is_spatial(self.cfg):
            result = self.greedy_result(n_starts or self.cfg.evaluation.eval_starts)
            return result.successes, result.n_starts
        if self._probe is None:
            from forcerl_cli.evaluation.during_training import ModelProbe

            self._probe = ModelProbe(self.cfg, n_starts)
        return self._probe.successes(self.model), len(self._probe.starts)

    def greedy_result(self, n_starts: int | None) -> Any:
        """The greedy policy through the test protocol: ``any_policy.evaluate_policy`` on
        the planar env, ``evaluation.spatial.evaluate_spatial_policy`` on a spatial one."""
        if is_spatial(self.cfg):
            from forcerl_cli.evaluation.spatial import evaluate_spatial_policy

            return evaluate_spatial_policy(self.cfg, spatial_act(self.cfg, self.model),
                                           n_starts, name="greedy")
        from forcerl_cli.evaluation.any_policy import evaluate_policy

        return evaluate_policy(self.cfg, self.model, observation=self.cfg.learning.observation,
                               n_starts=n_starts, name="greedy")

    def note_evaluation(self, row: dict[str, Any]) -> None:
        for key in ("success_rate", "ci_low", "ci_high", "episode"):  # as SB3's EvalCallback
            self.model.logger.record(f"eval/{key}", row[key])
        with sb3_output():
            self.model.logger.dump(int(self.model.num_timesteps))


def _callback(learner: SB3Learner, take: Callable[[Chunk], bool]) -> Any:
    """An SB3 callback whose ``_on_step`` turns the step's ended episodes into a chunk and
    returns what ``take`` says (SB3's bool contract: False stops ``learn``)."""
    from stable_baselines3.common.callbacks import BaseCallback

    class Episodes(BaseCallback):
        def __init__(self) -> None:
            super().__init__()
            self.acc = np.zeros((learner.model.get_env().num_envs, 2))
            self.t_last = time.perf_counter()
            self.stopped = False

        def _on_step(self) -> bool:
            rows = learner.episodes_of_step(self.locals, self.acc)
            chunk = Chunk(episode_rows(rows), time.perf_counter() - self.t_last)
            self.stopped = not take(chunk)
            self.t_last = time.perf_counter()
            return not self.stopped

    return Episodes()
