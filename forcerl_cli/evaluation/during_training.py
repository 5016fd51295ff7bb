"""Greedy evaluation during training (every learner): the schedule and the fast probe.

Every ``evaluation.eval_every`` episodes (0 = auto, see ``eval_interval``; -1 = off) the
learner's greedy policy runs the test simulation of ``protocol.evaluate`` from the first
``evaluation.eval_starts`` of the evaluation starts (the same starts for every learner and
every evaluation).  The row it gives (``point``) goes to ``evaluations.csv``.

``TableProbe`` evaluates a guide table like ``protocol.evaluate`` does, with one saving: a
start stops simulating once it has succeeded (the outcome can no longer change), so a good
policy costs a fraction of the 6 s horizon.  Its success count (what training records)
comes from ``CompiledArm.greedy_success``, which steps with the training kernel's compiled
``learning_step``, so that ``train`` compiles no evaluation kernel; the full outcome
categories (and a lookup every substep) take ``CompiledArm.rollout``.
``tests/test_eval_curve.py`` checks both against ``protocol.evaluate``.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from forcerl_cli.config import ExperimentConfig
from forcerl_cli.evaluation.outcomes import classify
from forcerl_cli.evaluation.stats import wilson_interval
from forcerl_cli.sim import layouts as lay
from forcerl_cli.sim.compiled import CompiledArm, CompiledRollout, evaluation_starts, start_rng

AUTO_MAX_EVALUATIONS = 10
AUTO_MIN_EVALUATIONS = 5
"""auto: at least this many points on every learner's curve (eval_curve.png)"""
AUTO_SHARE = 0.10
"""auto: the table's evaluations cost at most this share of its training loop"""
EVAL_COST = 1.5
"""a simulated second of evaluation costs about this many of training (per-start set-up,
full 6 s horizons of failing starts; measured 11 % for 8 % of the simulated time)"""


def eval_interval(cfg: ExperimentConfig, override: int | None = None) -> int | None:
    """Episodes between two evaluations, or None when off.

    ``eval_every: 0`` (auto) spreads 10 evaluations over ``episodes.count``, fewer for the
    table: its training loop is so fast (~0.2 ms per episode) that an evaluation of 20
    starts x 6 s costs as much as ~40 training episodes, so auto allows as many as fit in
    10 % of the training loop's cost (every start counted at the full horizon, a simulated
    second of evaluation as ``EVAL_COST`` of training), but never fewer than five, so that
    every run has a curve: five for 1,000-episode tables (under a tenth of a second),
    ten for 10,000 episodes.
    """
    every = cfg.evaluation.eval_every if override is None else override
    if every < 0:
        return None
    if every > 0:
        return every
    ep, n = cfg.episodes, AUTO_MAX_EVALUATIONS
    if cfg.learning.algorithm == "q_learning":
        train_s = ep.count * ep.steps * cfg.simulation.step_duration
        eval_s = EVAL_COST * cfg.evaluation.eval_starts * cfg.evaluation.duration
        n = max(AUTO_MIN_EVALUATIONS, min(n, math.floor(AUTO_SHARE * train_s / eval_s)))
    return max(1, math.ceil(ep.count / n))


def next_eval(done: int, every: int | None) -> int | None:
    """The first evaluation episode after ``done`` episodes."""
    return None if every is None else (done // every + 1) * every


def point(episode: int, env_steps: int, wall_seconds: float, successes: int,
          n: int) -> dict[str, Any]:
    """One ``evaluations.csv`` row."""
    lo, hi = wilson_interval(successes, n)
    return {"episode": episode, "env_steps": env_steps, "wall_seconds": wall_seconds,
            "success_rate": successes / n, "ci_low": lo, "ci_high": hi,
            "successes": successes, "n_starts": n}


class TableProbe:
    """The fast greedy evaluation of a guide table (see the module docstring)."""

    def __init__(self, cfg: ExperimentConfig, n_starts: int | None = None):
        self.cfg = cfg
        self.starts = evaluation_starts(cfg, n_starts or cfg.evaluation.eval_starts)
        self._n = round(cfg.evaluation.duration / cfg.simulation.dt)
        self._arm: CompiledArm | None = None  # made on first use (it imports the kernels)

    def outcomes(self, guide: np.ndarray) -> list[str]:
        """The outcome (``outcomes.OUTCOMES``) of each start under the greedy ``guide``."""
        guide = np.ascontiguousarray(guide, dtype=np.int64).reshape(-1)
        sim = CompiledRollout(self.cfg, lay.POLICY_GUIDE, guide, self._n,
                              self.cfg.evaluation.lookup)
        out = []
        for i, q in enumerate(self.starts):
            s = sim.run(i, q, stop_at_success=True).summary
            out.append(classify(blown_up=s.status != lay.OK, success=s.success >= 0,
                                recess=s.recess >= 0, contact=s.first_contact >= 0))
        return out

    def successes(self, guide: np.ndarray) -> int:
        """How many starts succeed under the greedy ``guide``."""
        if self.cfg.evaluation.lookup != "step":
            return sum(o == "success" for o in self.outcomes(guide))
        guide = np.ascontiguousarray(guide, dtype=np.int64).reshape(-1)
        if self._arm is None:
            self._arm = CompiledArm(self.cfg)
        return sum(self._arm.greedy_success(q, guide, self._n, start_rng(self.cfg, i))
                   for i, q in enumerate(self.starts))


class ModelProbe:
    """The fast greedy evaluation of an SB3 model (anything with ``predict``).

    The protocol of ``any_policy.evaluate_policy`` (one action per step duration from the
    observation, to the evaluation horizon), with all starts stepped together: one batched
    ``predict(obs, deterministic=True)`` per step for every start still running, instead of
    one call per start and step, and a start stops once it has succeeded.
    ``tests/test_sb3.py`` checks its count equals ``evaluate_policy``'s.
    """

    def __init__(self, cfg: ExperimentConfig, n_starts: int | None = None):
        from forcerl_cli.envs.wallpush import WallPushEnv

        self.cfg = cfg
        self.starts = evaluation_starts(cfg, n_starts or cfg.evaluation.eval_starts)
        self._envs = [WallPushEnv(cfg, observation=cfg.learning.observation)
                      for _ in self.starts]
        self._nsub = cfg.simulation.substeps_per_step
        self._n = round(cfg.evaluation.duration / cfg.simulation.dt)

    def successes(self, model: Any) -> int:
        obs = [env.reset(options={"q": (float(q[0]), float(q[1]))})[0]
               for env, q in zip(self._envs, self.starts, strict=True)]
        active, done, k = list(range(len(self._envs))), 0, 0
        while k < self._n and active:
            actions, _ = model.predict(np.array([obs[i] for i in active]), deterministic=True)
            n = min(self._nsub, self._n - k)
            still = []
            for i, a in zip(active, np.asarray(actions).reshape(-1), strict=True):
                e = self._envs[i].advance(int(a), n, stop_at_success=True)
                if e.success_k >= 0:
                    done += 1
                elif e.status == lay.OK:
                    obs[i] = self._envs[i].current_observation()
                    still.append(i)
            active, k = still, k + n
        return done
