"""The compiled arm's named face: a config packed once, named calls, named results.

``CompiledArm(cfg)`` packs the kernel parameters of ``cfg`` (and of one perturbation draw)
once and runs the kernels of ``kernels`` by name: ``sample_start`` / ``sample_starts``,
``rollout`` (a policy code of ``layouts.POLICY_CODES`` from a start at rest), ``replay``
(given actions from a given state, recorded), ``greedy_success`` (the training kernel's
fast probe) and ``regulate`` (the force hand-over).  Every result is a named tuple or a
``layouts.Rows`` record read by column name; no caller outside ``sim/`` spells a kernel's
positional argument list or a column number.  ``evaluation_starts`` and ``start_rng`` give
the evaluation starts and the generator of each start (``docs/model.md``, section
"Evaluation protocol"): every policy sees the same starts and the same noise.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from forcerl_cli.config import ExperimentConfig
from forcerl_cli.errors import EvaluationError
from forcerl_cli.sim import layouts as lay


@dataclass(frozen=True, slots=True)
class Rollout:
    """One simulated start: the kernel's summary, the record of the simulated substeps
    (``layouts.RECORD`` rows by name; None unless recorded) and the state after the last
    one (``layouts.STATE``)."""

    summary: lay.RolloutSummary
    record: lay.Rows | None
    state: np.ndarray


@dataclass(frozen=True, slots=True)
class Regulated:
    """The force hand-over: its status (``layouts.OK`` or ``BLOWN_UP``) and the regulated
    substeps as ``layouts.RECORD`` rows."""

    status: int
    record: lay.Rows


CALL_SUBSTEPS = 2_000_000
"""the most substeps one compiled call simulates where a long simulation splits exactly
into whole steps (about 0.1 s of work), so that a signal handler runs between two calls: a
training episode (``rl.learning``), a test rollout or a probe start (``CompiledArm``)"""


def start_state(q: Any, dq: Any = (0.0, 0.0)) -> np.ndarray:
    """A simulation state (``layouts.STATE``) at joint angles ``q`` [rad] and speeds ``dq``
    [rad/s] (default at rest), outside the recess, nothing commanded yet."""
    st = np.zeros(lay.N_STATE)
    st[lay.S_Q1], st[lay.S_Q2], st[lay.S_DQ1], st[lay.S_DQ2] = q[0], q[1], dq[0], dq[1]
    return st


class CompiledArm:
    """The compiled kernels of one config (and one perturbation ``draw``), packed once."""

    def __init__(self, cfg: ExperimentConfig, draw: Any = None, *,
                 params: np.ndarray | None = None):
        from forcerl_cli.sim import kernels

        self.cfg = cfg
        self._k = kernels
        self.p = kernels.pack(cfg, draw) if params is None else params
        """the packed kernel parameters (``kernels.pack``; ``params`` when given, e.g. an
        env's ``params`` as it simulates them)"""
        self._rollout = kernels.rollout
        self.call_substeps = CALL_SUBSTEPS
        """a longer unrecorded rollout or probe runs in calls of at most this many"""
        self._mujoco = None
        if cfg.simulation.engine == "mujoco":  # the same calls on MuJoCo (docs/engines.md)
            from forcerl_cli.sim.mujoco_engine import MujocoArm

            self._mujoco = MujocoArm(cfg, draw, params=self.p)
            self._rollout = self._mujoco.rollout

    def sample_start(self, rng: np.random.Generator) -> tuple[float, float]:
        """One random start (q1, q2) [rad] (``task.sample_start``: at rest, tool x in
        [episodes.start_x_min, wall.x1)), drawn from ``rng``."""
        st = np.zeros(lay.N_STATE)
        self._k.sample_start(self.p, rng, st)
        return float(st[lay.S_Q1]), float(st[lay.S_Q2])

    def sample_starts(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """``n`` random starts from ``rng``, shape (n, 2) [rad]."""
        out = np.empty((n, 2))
        for i in range(n):
            out[i] = self.sample_start(rng)
        return out

    def rollout(self, q: Any, n_substeps: int, *, policy: int, rng: np.random.Generator,
                guide: np.ndarray | None = None, action: int = 0,
                actions: np.ndarray | None = None, lookup_every_substep: bool = False,
                record: bool = False, stop_at_success: bool = False,
                state: np.ndarray | None = None) -> Rollout:
        """Simulate ``n_substeps`` from a start at rest at ``q`` (or from ``state``) under
        ``policy`` (``layouts.POLICY_*``): the ``guide`` table, random, the constant
        ``action`` or the given ``actions`` (one per step duration).  With ``record`` the
        result holds every substep; with ``stop_at_success`` it ends after the substep of
        success, its state the one a hand-over starts from."""
        st = start_state(q) if state is None else np.array(state, dtype=np.float64)
        guide = _NO_GUIDE if guide is None else guide
        actions = _NO_ACTIONS if actions is None else actions
        if not record and n_substeps > self.call_substeps and \
                self._splits(policy, lookup_every_substep):
            return Rollout(self._rollout_parts(st, n_substeps, policy, guide, action, actions,
                                               lookup_every_substep, rng, stop_at_success),
                           None, st)
        rec = lay.RECORD.zeros(n_substeps if record else 1)
        summary = lay.RolloutSummary(*self._rollout(
            self.p, st, n_substeps, policy, guide, action, actions, lookup_every_substep, rng,
            rec, record, stop_at_success))
        rows = None
        if record:  # a run cut short keeps only its rows
            n = summary.substeps
            rows = lay.RECORD.rows(rec if n == n_substeps else rec[:n].copy())
        return Rollout(summary, rows, st)

    def _part(self) -> int:
        """Substeps of one call of a split simulation: whole steps, ``call_substeps`` at most
        (one step at least)."""
        nsub = self.cfg.simulation.substeps_per_step
        return max(nsub, self.call_substeps // nsub * nsub)

    def _splits(self, policy: int, lookup_every_substep: bool) -> bool:
        """Whether a rollout split at step boundaries simulates exactly what one call does:
        native, actions not given by step number, and a command delay line that holds the
        last step's command alone at each boundary (no delay, or one no longer than a step
        while the command changes only at steps)."""
        nsub, delay = self.cfg.simulation.substeps_per_step, int(self.p[self._k.P_DELAY])
        per_substep = lookup_every_substep and policy == lay.POLICY_GUIDE
        return self._mujoco is None and policy != lay.POLICY_SEQUENCE and \
            (delay == 0 or (delay <= nsub and not per_substep))

    def _rollout_parts(self, st: np.ndarray, n: int, policy: int, guide: np.ndarray,
                       action: int, actions: np.ndarray, lookup: bool,
                       rng: np.random.Generator, stop: bool) -> lay.RolloutSummary:
        """The rollout of ``n`` substeps in calls of ``_part()`` substeps, its summary
        joined from theirs (each event at its first substep, the peak over all)."""
        rec = lay.RECORD.zeros(1)
        events, peak, last, stage1, done = [-1, -1, -1], 0.0, 0.0, 0, 0
        while True:
            s = lay.RolloutSummary(*self._rollout(
                self.p, st, min(self._part(), n - done), policy, guide, action, actions,
                lookup, rng, rec, False, stop))
            events = [e if e >= 0 or k < 0 else done + k
                      for e, k in zip(events, (s.first_contact, s.recess, s.success),
                                      strict=True)]
            peak, last, stage1 = max(peak, s.peak_force), s.final_force, max(stage1, s.stage1)
            done += s.substeps
            if s.status != lay.OK or done >= n or (stop and s.success >= 0):
                return lay.RolloutSummary(s.status, *events, peak, last, stage1, done)

    def replay(self, state: np.ndarray, actions: np.ndarray) -> Rollout:
        """The exact 1 ms simulation of ``actions`` (one per step duration) from ``state``
        (``layouts.STATE``), every substep recorded.  Deterministic: no draw is made."""
        n = len(actions) * self.cfg.simulation.substeps_per_step
        return self.rollout(None, n, policy=lay.POLICY_SEQUENCE, rng=np.random.default_rng(0),
                            actions=np.asarray(actions, dtype=np.int64), record=True,
                            state=state)

    def greedy_success(self, q: Any, guide: np.ndarray, n_substeps: int,
                       rng: np.random.Generator) -> bool:
        """Whether the greedy policy of ``guide`` succeeds from ``q`` within ``n_substeps``
        (``kernels.greedy_success``: stepped by the training kernel's ``learning_step``;
        on MuJoCo, the rollout that stops at success)."""
        if self._mujoco is not None:
            r = self.rollout(q, n_substeps, policy=lay.POLICY_GUIDE, rng=rng, guide=guide,
                             stop_at_success=True)
            return r.summary.status == lay.OK and r.summary.success >= 0
        st, rk4, done = start_state(q), self._k.integrator_arg(self.p), 0
        while True:  # in calls of whole steps (``_part``): the same steps as one call
            m = min(self._part(), n_substeps - done)
            status, success = self._k.greedy_success(self.p, st, guide, m, rng, rk4)
            done += m
            if status != lay.OK or success or done >= n_substeps:
                return bool(success)

    def regulate(self, state: np.ndarray, n_substeps: int, *, first_substep: int,
                 f_ref: float, gains: np.ndarray, f_measured: float) -> Regulated:
        """The force regulator for ``n_substeps`` from ``state`` (in place): the first
        regulated substep is substep ``first_substep`` of the run, ``f_measured`` [N] the
        normal force measured before it, ``gains`` a ``layouts.GAINS`` row."""
        rows = lay.RECORD.zeros(n_substeps)
        regulate = self._k.regulate if self._mujoco is None else self._mujoco.regulate
        status, n = regulate(self.p, state, n_substeps, first_substep, f_ref, gains,
                             f_measured, rows, True)
        return Regulated(int(status), lay.RECORD.rows(rows[:n]))


_NO_GUIDE = np.zeros(1, np.int64)
_NO_ACTIONS = np.zeros(1, np.int64)


class CompiledRollout:
    """``CompiledArm.rollout`` of one policy (a ``layouts.POLICY_CODES`` code and its
    ``action``) under one config, over ``n_substeps`` [substeps], start after start.

    ``guide`` is the flat guide table (greedy policy); ``lookup`` ``step`` or ``substep``.
    """

    def __init__(self, cfg: ExperimentConfig, policy: int, guide: np.ndarray | None,
                 n_substeps: int, lookup: str, action: int = 0):
        self.cfg, self.guide, self.n = cfg, guide, n_substeps
        self.arm = CompiledArm(cfg)
        self.policy, self.action = policy, action
        self.every = lookup == "substep"

    def run(self, index: int, q: np.ndarray, *, record: bool = False,
            stop_at_success: bool = False) -> Rollout:
        """Simulate start number ``index`` from q (at rest, outside the recess) with its
        own generator (``start_rng``)."""
        return self.arm.rollout(q, self.n, policy=self.policy, rng=start_rng(self.cfg, index),
                                guide=self.guide, action=self.action,
                                lookup_every_substep=self.every, record=record,
                                stop_at_success=stop_at_success)


def evaluation_starts(cfg: ExperimentConfig, n: int, seed: int | None = None) -> np.ndarray:
    """``n`` random starts (q1, q2), shape (n, 2) [rad], from ``CompiledArm.sample_start``.

    The generator is seeded with ``seed`` (default ``evaluation.seed``), so the same
    config always gives the same starts, whatever the policy.
    """
    if n < 1:
        raise EvaluationError(f"n_starts = {n}: must be >= 1")
    rng = np.random.Generator(np.random.PCG64(cfg.evaluation.seed if seed is None else seed))
    return CompiledArm(cfg).sample_starts(n, rng)


def start_rng(cfg: ExperimentConfig, index: int) -> np.random.Generator:
    """The generator of start number ``index``'s rollout (sensor noise, the random policy)."""
    return np.random.Generator(np.random.PCG64(np.random.SeedSequence(
        [cfg.evaluation.seed, 1, index])))
