"""The starts of the test simulation and the compiled rollout of a policy from one start
(``docs/model.md``, section "Evaluation protocol").

Starts come from ``kernels.sample_start`` with a generator seeded by ``evaluation.seed``,
so every policy sees the same starts.  The random policy draws from its own generator per
start (seeded by the evaluation seed and the start index).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from forcerl_cli.config import ExperimentConfig
from forcerl_cli.errors import EvaluationError
from forcerl_cli.evaluation.policies import Policy
from forcerl_cli.sim import layouts as lay
from forcerl_cli.sim.simulation import inside_wall

THESIS_START = (1.0, 1.0)
"""the start of the thesis's test simulation, q = (1, 1) rad"""


def evaluation_starts(cfg: ExperimentConfig, n: int, seed: int | None = None) -> np.ndarray:
    """``n`` random starts (q1, q2), shape (n, 2) [rad], from ``kernels.sample_start``.

    The generator is seeded with ``seed`` (default ``evaluation.seed``), so the same
    config always gives the same starts, whatever the policy.
    """
    from forcerl_cli.sim import kernels

    if n < 1:
        raise EvaluationError(f"n_starts = {n}: must be >= 1")
    p = kernels.pack(cfg)
    rng = np.random.Generator(np.random.PCG64(cfg.evaluation.seed if seed is None else seed))
    st = np.zeros(lay.N_STATE)
    out = np.empty((n, 2))
    for i in range(n):
        kernels.sample_start(p, rng, st)
        out[i] = st[lay.S_Q1], st[lay.S_Q2]
    return out


def start_rng(cfg: ExperimentConfig, index: int) -> np.random.Generator:
    """The generator of start number ``index``'s rollout (sensor noise, the random policy)."""
    return np.random.Generator(np.random.PCG64(np.random.SeedSequence(
        [cfg.evaluation.seed, 1, index])))


def check_start(cfg: ExperimentConfig, q: tuple[float, float]) -> None:
    """Refuse a start that puts the tool inside the wall (``sim.simulation.inside_wall``)."""
    reason = inside_wall(cfg, float(q[0]), float(q[1]))
    if reason:
        raise EvaluationError(reason)


def parse_start(text: str) -> tuple[float, float]:
    """``'1,1'`` -> (1.0, 1.0) [rad]."""
    parts = text.replace(" ", "").split(",")
    try:
        q1, q2 = (float(v) for v in parts)
    except ValueError:
        raise EvaluationError(f"start {text!r}: must be two angles Q1,Q2 in rad, "
                              "e.g. 1,1") from None
    return q1, q2


@dataclass(frozen=True, slots=True)
class Rollout:
    """One simulated start: the kernel's summary, the record of the simulated substeps
    (``layouts.RECORD`` rows; None unless recorded) and the state after the last one."""

    summary: lay.RolloutSummary
    record: np.ndarray | None
    state: np.ndarray


class CompiledRollout:
    """``kernels.rollout`` of one policy under one config, over ``n_substeps`` [substeps].

    ``guide`` is the flat guide table (greedy policy); ``lookup`` ``step`` or ``substep``.
    """

    def __init__(self, cfg: ExperimentConfig, policy: Policy, guide: np.ndarray,
                 n_substeps: int, lookup: str):
        from forcerl_cli.sim import kernels

        self.cfg, self.policy, self.guide, self.n = cfg, policy, guide, n_substeps
        self.p = kernels.pack(cfg)
        self.code = lay.POLICY_CODES[policy.kind]
        self.every = lookup == "substep"
        self._rec = lay.RECORD.zeros(n_substeps)
        self._none = lay.RECORD.zeros(1)
        self._actions = np.zeros(1, np.int64)

    def run(self, index: int, q: np.ndarray, *, record: bool = False,
            stop_at_success: bool = False) -> Rollout:
        """Simulate start number ``index`` from q (at rest, outside the recess); with
        ``stop_at_success`` the run ends after the substep of success."""
        from forcerl_cli.sim import kernels

        st = np.zeros(lay.N_STATE)
        st[lay.S_Q1], st[lay.S_Q2] = q[0], q[1]
        rng = start_rng(self.cfg, index)
        rec = self._rec if record else self._none
        out = lay.RolloutSummary(*kernels.rollout(
            self.p, st, self.n, self.code, self.guide, self.policy.action, self._actions,
            self.every, rng, rec, record, stop_at_success))
        return Rollout(out, rec[:out.substeps].copy() if record else None, st)
