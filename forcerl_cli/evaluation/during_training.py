"""Greedy evaluation during training (every learner): the schedule and the fast probe.

Every ``evaluation.eval_every`` episodes (0 = auto: a tenth of ``episodes.count``; -1 =
off) the learner's greedy policy runs the test simulation of ``protocol.evaluate`` from the
first ``evaluation.eval_starts`` of the evaluation starts (the same starts for every
learner and every evaluation).  The row it gives (``point``) goes to ``evaluations.csv``.

``TableProbe`` evaluates a guide table like ``protocol.evaluate`` does, with one saving: a
start stops simulating once it has succeeded (its outcome can no longer change), so a good
policy costs a fraction of the 6 s horizon.  It simulates in segments of whole learning
steps with ``kernels.rollout``, whose state (joint angles and speeds, recess latch, hold
counter) carries over from one segment to the next; ``tests/test_eval_curve.py`` checks
that its outcomes equal ``protocol.evaluate``'s.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from forcerl_cli.config import ExperimentConfig
from forcerl_cli.evaluation.protocol import evaluation_starts
from forcerl_cli.evaluation.stats import wilson_interval

SEGMENT_SECONDS = 1.0  # simulated time per rollout call of the probe [s]


def eval_interval(cfg: ExperimentConfig, override: int | None = None) -> int | None:
    """Episodes between two evaluations, or None when off."""
    every = cfg.evaluation.eval_every if override is None else override
    if every < 0:
        return None
    if every == 0:
        return max(1, cfg.episodes.count // 10)
    return every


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
        from forcerl_cli import kernels

        self.cfg = cfg
        self.starts = evaluation_starts(cfg, n_starts or cfg.evaluation.eval_starts)
        self._p = kernels.pack(cfg)
        self._every_substep = cfg.evaluation.lookup == "substep"
        nsub = cfg.simulation.substeps_per_step
        self._n_total = round(cfg.evaluation.duration / cfg.simulation.dt)
        self._segment = max(1, round(SEGMENT_SECONDS / cfg.simulation.dt) // nsub) * nsub

    def outcomes(self, guide: np.ndarray) -> list[str]:
        """The outcome (``protocol.OUTCOMES``) of each start under the greedy ``guide``."""
        from forcerl_cli import kernels

        guide = np.ascontiguousarray(guide, dtype=np.int64).reshape(-1)
        rec = np.zeros((1, kernels.N_REC))
        actions = np.zeros(1, np.int64)
        rng = np.random.Generator(np.random.PCG64(0))  # unused by the greedy policy
        out = []
        for q in self.starts:
            st = np.array([q[0], q[1], 0.0, 0.0, 0.0, 0.0])
            done, contact, recess, success, blown = 0, False, False, False, False
            while done < self._n_total and not success:
                n = min(self._segment, self._n_total - done)
                status, fc, rc, sa, *_ = kernels.rollout(
                    self._p, st, n, kernels.POLICY_GUIDE, guide, 0, actions,
                    self._every_substep, rng, rec, False)
                contact |= fc >= 0
                recess |= rc >= 0
                success |= sa >= 0
                done += n
                if status != kernels.OK:
                    blown = True
                    break
            out.append("blown_up" if blown else "success" if success else
                       "recess_no_hold" if recess else "stage1_only" if contact else
                       "no_contact")
        return out

    def successes(self, guide: np.ndarray) -> int:
        return sum(o == "success" for o in self.outcomes(guide))
