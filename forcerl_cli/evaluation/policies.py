"""The policies of the test simulation: ``greedy`` (the learned guide table), ``random`` and
``constant`` (one force direction), and the baselines every evaluation may add
(``docs/model.md``, section "Evaluation protocol")."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from forcerl_cli.config import ExperimentConfig
from forcerl_cli.errors import EvaluationError
from forcerl_cli.sim.actions import action_angle, nearest_action

BASELINES = ("random", "constant:0")
"""the baseline policies of ``--baselines``: uniform random, and always +x"""


@dataclass(frozen=True, slots=True, kw_only=True)
class Policy:
    """What drives the arm: ``greedy`` (guide table), ``random`` or ``constant`` (one action)."""

    kind: str
    action: int = -1
    """the action of a constant policy (nearest to the requested angle)"""
    angle_deg: float = math.nan
    """the requested direction of a constant policy [deg]"""

    @property
    def name(self) -> str:
        return f"constant:{self.angle_deg:g}" if self.kind == "constant" else self.kind

    @property
    def slug(self) -> str:
        """File-name form: ``greedy``, ``random``, ``constant-90deg``."""
        return f"constant{self.angle_deg:+g}deg" if self.kind == "constant" else self.kind


def parse_policy(text: str, n_actions: int) -> Policy:
    """``greedy``, ``random`` or ``constant:ANGLE_DEG`` (0 = +x; the nearest action is used)."""
    kind, _, arg = text.strip().partition(":")
    if kind in ("greedy", "random") and not arg:
        return Policy(kind=kind)
    if kind == "constant":
        try:
            angle = float(arg)
        except ValueError:
            angle = math.nan
        if math.isfinite(angle):
            a = nearest_action(math.radians(angle), n_actions)
            return Policy(kind="constant", action=a, angle_deg=angle)
    raise EvaluationError(f"policy {text!r}: must be greedy, random or constant:ANGLE_DEG "
                          "(e.g. constant:0 for always +x)")


def action_angle_deg(a: int, n_actions: int) -> float:
    """Direction of action ``a`` [deg]."""
    return math.degrees(action_angle(a, n_actions))


def check_guide(cfg: ExperimentConfig, policy: Policy, guide: np.ndarray | None) -> np.ndarray:
    """The guide table a greedy policy reads, flat int64 of ``n_states`` (zeros otherwise)."""
    if policy.kind != "greedy":
        return np.zeros(cfg.n_states, np.int64)
    if guide is None:
        raise EvaluationError("policy greedy needs a learned guide table: evaluate a run "
                              "folder, or choose the policy random or constant:ANGLE_DEG")
    guide = np.ascontiguousarray(guide, dtype=np.int64).reshape(-1)
    if guide.shape != (cfg.n_states,):
        raise EvaluationError(f"guide table of {guide.shape[0]} states does not fit the "
                              f"config's {cfg.n_states}")
    return guide
