"""The results of the test simulation as dataclasses: one ``StartResult`` per start, the
``Trace`` of a traced start, and ``EvaluationResult`` for one policy over all starts
(``docs/model.md``, section "Evaluation protocol")."""

from __future__ import annotations

import math
import statistics
from dataclasses import dataclass, field
from typing import Any

from forcerl_cli.config import ExperimentConfig
from forcerl_cli.evaluation.handover import HandoverMetrics
from forcerl_cli.evaluation.outcomes import OUTCOMES, classify
from forcerl_cli.evaluation.policies import Policy
from forcerl_cli.evaluation.stats import wilson_interval
from forcerl_cli.sim.layouts import Rows
from forcerl_cli.sim.model import forward_kinematics


@dataclass(frozen=True, slots=True, kw_only=True)
class StartResult:
    """The outcome of one test simulation.  Times are from the start; None = never."""

    index: int
    q0: tuple[float, float]
    """start joint angles [rad] (at rest)"""
    tool0: tuple[float, float]
    """start tool position (x, y) [m]"""
    outcome: str
    """one of ``OUTCOMES``"""
    first_contact_s: float | None
    recess_s: float | None
    """time the tool entered the recess [s]"""
    success_s: float | None
    peak_force_n: float
    """largest |F_ext| over the simulation [N]"""
    final_force_n: float
    """|F_ext| at the last substep [N]"""
    handover: HandoverMetrics | None = None

    def row(self) -> dict[str, Any]:
        """Flat mapping for the per-start CSV and JSON."""
        out: dict[str, Any] = {
            "start": self.index, "q1_rad": self.q0[0], "q2_rad": self.q0[1],
            "x0_m": self.tool0[0], "y0_m": self.tool0[1], "outcome": self.outcome,
            "first_contact_s": self.first_contact_s, "recess_s": self.recess_s,
            "success_s": self.success_s, "peak_force_n": self.peak_force_n,
            "final_force_n": self.final_force_n,
        }
        if self.handover is not None:
            h = self.handover
            out |= {"handover_s": h.start_s, "settling_s": h.settling_s,
                    "overshoot_n": h.overshoot_n, "overshoot_pct": h.overshoot_pct,
                    "steady_state_error_n": h.steady_state_error_n}
        return out


def seconds(cfg: ExperimentConfig, k: int) -> float | None:
    """Substep ``k`` as a time from the start [s]; None for -1 (never)."""
    return None if k < 0 else round(k * cfg.simulation.dt, 9)


def start_result(cfg: ExperimentConfig, index: int, q: Any, *, blown_up: bool,
                 first_contact: int, recess: int, success: int, peak: float, last: float,
                 handover: HandoverMetrics | None) -> StartResult:
    """The ``StartResult`` of start ``index`` from rest at ``q`` [rad], its events given as
    substeps from the start (-1 = never) and its forces [N]."""
    x0, y0 = forward_kinematics(cfg.arm, q)
    return StartResult(
        index=index, q0=(float(q[0]), float(q[1])), tool0=(float(x0), float(y0)),
        outcome=classify(blown_up=blown_up, success=success >= 0, recess=recess >= 0,
                         contact=first_contact >= 0),
        first_contact_s=seconds(cfg, first_contact), recess_s=seconds(cfg, recess),
        success_s=seconds(cfg, success), peak_force_n=float(peak), final_force_n=float(last),
        handover=handover)


@dataclass(frozen=True, slots=True, kw_only=True)
class Trace:
    """The full record of one traced start, for figures, MCAP and Rerun.

    ``record`` has one row per substep in the ``layouts.RECORD`` layout, read by name
    (``record["fx"]``: time, joint angles and speeds, tool position and speed, contact and
    commanded forces, action, latch and success counter, each with its unit in the field
    table).  ``events`` maps
    ``first_contact_s``, ``recess_s``, ``success_s`` and ``handover_s`` to times [s] or None.
    """

    start_index: int
    record: Rows
    events: dict[str, float | None]


class Outcomes:
    """The success figures of a result whose ``starts`` each have an ``outcome``
    (``OUTCOMES``): ``EvaluationResult``, and the spatial ``SpatialResult``."""

    __slots__ = ()
    starts: Any

    @property
    def n_starts(self) -> int:
        return len(self.starts)

    @property
    def successes(self) -> int:
        return sum(r.outcome == "success" for r in self.starts)

    @property
    def success_rate(self) -> float:
        return self.successes / self.n_starts if self.n_starts else math.nan

    @property
    def success_ci95(self) -> tuple[float, float]:
        """95 % Wilson interval of the success rate."""
        return wilson_interval(self.successes, self.n_starts)

    def outcome_counts(self) -> dict[str, int]:
        return {o: sum(r.outcome == o for r in self.starts) for o in OUTCOMES}


@dataclass(frozen=True, slots=True, kw_only=True)
class EvaluationResult(Outcomes):
    """One policy over a set of starts.

    ``starts`` are the per-start ``StartResult`` rows, in start order; ``traces`` maps a
    start index to its ``Trace`` (only the starts asked for with ``trace``).
    """

    policy: Policy
    duration_s: float
    lookup: str
    evaluation_seed: int | None
    """seed of the random starts; None for given starts"""
    hold_force_n: float | None
    starts: tuple[StartResult, ...]
    traces: dict[int, Trace] = field(default_factory=dict)

    def summary(self) -> dict[str, Any]:
        """JSON-ready summary (``summary.json``, ``--json``)."""
        times = [r.success_s for r in self.starts if r.success_s is not None]
        peaks = [r.peak_force_n for r in self.starts]
        lo, hi = self.success_ci95
        out: dict[str, Any] = {
            "policy": self.policy.name, "n_starts": self.n_starts, "successes": self.successes,
            "success_rate": self.success_rate, "success_ci95": [lo, hi],
            "median_time_to_success_s": statistics.median(times) if times else None,
            "median_peak_force_n": statistics.median(peaks) if peaks else None,
            "max_peak_force_n": max(peaks) if peaks else None,
            "outcomes": self.outcome_counts(), "duration_s": self.duration_s,
            "lookup": self.lookup, "evaluation_seed": self.evaluation_seed,
            "hold_force_n": self.hold_force_n,
        }
        hand = [r.handover for r in self.starts if r.handover is not None]
        if self.hold_force_n is not None:
            settled = [h.settling_s for h in hand if h.settling_s is not None]
            out |= {
                "handovers": len(hand), "settled": len(settled),
                "median_settling_s": statistics.median(settled) if settled else None,
                "median_overshoot_n": statistics.median([h.overshoot_n for h in hand])
                if hand else None,
                "median_steady_state_error_n": statistics.median(
                    [h.steady_state_error_n for h in hand]) if hand else None,
            }
        if self.n_starts == 1:
            out |= self.starts[0].row()
        return out
