"""The test simulation (SPEC section 6): a policy drives the arm from fixed starts.

``evaluate`` runs the compiled ``kernels.rollout`` once per start and returns an
``EvaluationResult``: one ``StartResult`` per start and, for the traced starts, the full
per-substep record (``Trace``).  With ``hold_force`` the policy hands over, at success, to a
PI force regulator along the wall normal (``kernels.regulate``; ``reference_regulate`` is its
readable twin) and each start gets ``HandoverMetrics``.  This module does no IO except
``write_evaluation``.

=================  ==============================================================
outcome            meaning
=================  ==============================================================
success            pressed stage 2 longer than ``simulation.success_hold``
no_contact         never touched a wall
stage1_only        pressed stage 1 only, never entered the recess
recess_no_hold     entered the recess without steady contact on its floor
blown_up           the integrator diverged (a bug or a too stiff wall)
=================  ==============================================================

Starts come from ``kernels.sample_start`` with a generator seeded by
``evaluation.seed``, so every policy sees the same starts.  The random policy draws from
its own generator per start (seeded by the evaluation seed and the start index).
"""

from __future__ import annotations

import csv
import io
import json
import math
import statistics
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from forcerl_cli import layouts as lay
from forcerl_cli.config import ExperimentConfig
from forcerl_cli.errors import EvaluationError
from forcerl_cli.evaluation.stats import wilson_interval
from forcerl_cli.sim.actions import action_angle, nearest_action
from forcerl_cli.sim.model import forward_kinematics, jacobian
from forcerl_cli.sim.simulation import ArmState, reference_substep

OUTCOMES = ("success", "no_contact", "stage1_only", "recess_no_hold", "blown_up")
OUTCOME_TEXT = {
    "success": "success",
    "no_contact": "never touched a wall",
    "stage1_only": "pressed stage 1 only",
    "recess_no_hold": "entered the recess without steady contact",
    "blown_up": "simulation blew up",
}
THESIS_START = (1.0, 1.0)
STEADY_STATE_WINDOW = 0.5  # the steady-state error is the mean error over the last 0.5 s [s]


# -- policies -------------------------------------------------------------------------------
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
    raise EvaluationError(f"--policy {text!r}: must be greedy, random or constant:ANGLE_DEG "
                          "(e.g. constant:0 for always +x)")


BASELINES = ("random", "constant:0")


# -- results --------------------------------------------------------------------------------
@dataclass(frozen=True, slots=True, kw_only=True)
class HandoverMetrics:
    """How the force regulator settled after the hand-over at success."""

    force_ref_n: float
    """the regulated contact force F_ref [N]"""
    start_s: float
    """time of the hand-over (the first regulated substep) [s]"""
    initial_force_n: float
    """normal contact force measured at the hand-over [N]"""
    settling_s: float | None
    """time after the hand-over until |F - F_ref| stays within the band; None if never [s]"""
    overshoot_n: float
    """largest excursion past F_ref in the direction of the step [N] (0 if none)"""
    overshoot_pct: float
    """``overshoot_n`` in per cent of F_ref [%]"""
    steady_state_error_n: float
    """mean F - F_ref over the last 0.5 s of the horizon [N]"""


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


@dataclass(frozen=True, slots=True, kw_only=True)
class Trace:
    """The full record of one traced start, for figures, MCAP and Rerun.

    ``record`` has one row per substep in the ``layouts.RECORD`` layout (``R_*`` columns:
    time, joint angles and speeds, tool position and speed, contact and commanded forces,
    action, latch and success counter, each with its unit in the field table).  ``events`` maps
    ``first_contact_s``, ``recess_s``, ``success_s`` and ``handover_s`` to times [s] or None.
    """

    start_index: int
    record: np.ndarray
    events: dict[str, float | None]


@dataclass(frozen=True, slots=True, kw_only=True)
class EvaluationResult:
    """One policy over a set of starts (SPEC section 6).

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


# -- starts ---------------------------------------------------------------------------------
def evaluation_starts(cfg: ExperimentConfig, n: int, seed: int | None = None) -> np.ndarray:
    """``n`` random starts (q1, q2), shape (n, 2) [rad], from ``kernels.sample_start``.

    The generator is seeded with ``seed`` (default ``evaluation.seed``), so the same
    config always gives the same starts, whatever the policy.
    """
    from forcerl_cli import kernels

    if n < 1:
        raise EvaluationError(f"--starts {n}: must be >= 1")
    p = kernels.pack(cfg)
    rng = np.random.Generator(np.random.PCG64(cfg.evaluation.seed if seed is None else seed))
    st = np.zeros(lay.N_STATE)
    out = np.empty((n, 2))
    for i in range(n):
        kernels.sample_start(p, rng, st)
        out[i] = st[lay.S_Q1], st[lay.S_Q2]
    return out


def check_start(cfg: ExperimentConfig, q: tuple[float, float]) -> None:
    """Refuse a start that puts the tool inside the wall."""
    x, y = forward_kinematics(cfg.arm, np.array(q))
    w = cfg.wall
    if x > w.x2 or (x > w.x1 and abs(y) >= w.gap_half):
        raise EvaluationError(
            f"--start {q[0]:g},{q[1]:g}: the tool starts at ({x:.3f}, {y:.3f}) m, inside the "
            f"wall (stage 1 at x = {w.x1:g} m outside |y| < {w.gap_half:g} m, stage 2 at "
            f"x = {w.x2:g} m); choose angles with the tool in front of it, e.g. 1,1")


def parse_start(text: str) -> tuple[float, float]:
    """``'1,1'`` -> (1.0, 1.0) [rad]."""
    parts = text.replace(" ", "").split(",")
    try:
        q1, q2 = (float(v) for v in parts)
    except ValueError:
        raise EvaluationError(f"--start {text!r}: must be two angles Q1,Q2 in rad, "
                              "e.g. 1,1") from None
    return q1, q2


# -- hand-over --------------------------------------------------------------------------------
def regulator_gains(cfg: ExperimentConfig) -> np.ndarray:
    """Packed gains of ``kernels.regulate`` (``kernels.G_*`` order)."""
    e = cfg.evaluation
    return np.array([e.hold_kp, e.hold_ki, e.hold_damping, e.hold_tangential_damping,
                     e.hold_force_limit])


def reference_regulate(cfg: ExperimentConfig, state: ArmState, n_substeps: int, f_ref: float,
                       f_meas: float) -> np.ndarray:
    """Readable twin of ``kernels.regulate``: returns rows (Fx, Fy, ux, uy) per substep.

    PI on the contact force measured one substep earlier, along the wall normal (+x):
    u_x = F_ref + Kp e + Ki int(e dt) - Dn v_x, clamped to [0, hold_force_limit] with the
    integral frozen while clamped; u_y = -Dt v_y damps the motion along the wall.
    """
    e_ = cfg.evaluation
    integral, rows = 0.0, []
    for _ in range(n_substeps):
        v = jacobian(cfg.arm, state.q) @ state.dq
        e = f_ref - f_meas
        ux = f_ref + e_.hold_kp * e + e_.hold_ki * (integral + e * cfg.simulation.dt)
        ux -= e_.hold_damping * v[0]
        if ux > e_.hold_force_limit:
            ux = e_.hold_force_limit
        elif ux < 0.0:
            ux = 0.0
        else:
            integral += e * cfg.simulation.dt
        uy = -e_.hold_tangential_damping * v[1]
        F_ext = reference_substep(cfg, state, np.array([ux, uy]))
        f_meas = float(F_ext[0])
        rows.append((F_ext[0], F_ext[1], ux, uy))
    return np.array(rows).reshape(-1, 4)


def handover_metrics(cfg: ExperimentConfig, record: np.ndarray, f_ref: float,
                     f0: float) -> HandoverMetrics | None:
    """Settling time, overshoot and steady-state error of the regulated part of a record."""

    if len(record) == 0:
        return None
    f = record[:, lay.R_FX]
    t = record[:, lay.R_T]
    t0 = float(t[0])
    band = cfg.evaluation.settle_band * f_ref
    outside = np.flatnonzero(np.abs(f - f_ref) > band)
    if len(outside) == 0:
        settling: float | None = 0.0
    elif outside[-1] == len(f) - 1:
        settling = None
    else:
        settling = float(t[outside[-1] + 1] - t0)
    direction = 1.0 if f_ref >= f0 else -1.0
    overshoot = max(0.0, float(np.max(direction * (f - f_ref))))
    m = max(1, min(len(f), round(STEADY_STATE_WINDOW / cfg.simulation.dt)))
    return HandoverMetrics(
        force_ref_n=f_ref, start_s=t0, initial_force_n=f0, settling_s=settling,
        overshoot_n=overshoot, overshoot_pct=100.0 * overshoot / f_ref,
        steady_state_error_n=float(np.mean(f[-m:] - f_ref)))


# -- evaluation -------------------------------------------------------------------------------
def evaluate(cfg: ExperimentConfig, policy: Policy, *, guide: np.ndarray | None = None,
             starts: np.ndarray | None = None, n_starts: int | None = None,
             duration: float | None = None, lookup: str | None = None,
             hold_force: float | None = None, trace: tuple[int, ...] | str = ()
             ) -> EvaluationResult:
    """Run the test simulation of ``policy`` from every start.

    Parameters
    ----------
    guide : flat guide table, shape (n_states,), needed by the greedy policy.
    starts : given starts, shape (n, 2) [rad]; default ``n_starts`` random starts.
    duration, lookup : default ``evaluation.duration`` [s] and ``evaluation.lookup``.
    hold_force : regulate the contact force to this value after success [N].
    trace : start indices whose full record is kept, or ``"all"``.
    """
    from forcerl_cli import kernels

    ev = cfg.evaluation
    duration = ev.duration if duration is None else duration
    lookup = ev.lookup if lookup is None else lookup
    if lookup not in ("step", "substep"):
        raise EvaluationError(f"--lookup {lookup!r}: must be step or substep")
    if not duration > 0:
        raise EvaluationError(f"--duration {duration!r}: must be > 0 [s]")
    if hold_force is not None and not 0 < hold_force <= ev.hold_force_limit:
        raise EvaluationError(f"--hold-force {hold_force!r}: must be in (0, "
                              f"evaluation.hold_force_limit = {ev.hold_force_limit:g}] [N]")
    if policy.kind == "greedy":
        if guide is None:
            raise EvaluationError("policy greedy needs a learned guide table: evaluate a run "
                                  "folder, or choose --policy random or constant:ANGLE_DEG")
        guide = np.ascontiguousarray(guide, dtype=np.int64).reshape(-1)
        if guide.shape != (cfg.n_states,):
            raise EvaluationError(f"guide table of {guide.shape[0]} states does not fit the "
                                  f"config's {cfg.n_states}")
    else:
        guide = np.zeros(cfg.n_states, np.int64)
    seed: int | None = None
    if starts is None:
        seed = ev.seed
        starts = evaluation_starts(cfg, ev.starts if n_starts is None else n_starts)
    starts = np.asarray(starts, dtype=np.float64).reshape(-1, 2)
    for q in starts:
        check_start(cfg, (float(q[0]), float(q[1])))
    traced = set(range(len(starts))) if trace == "all" else set(trace)

    p = kernels.pack(cfg)
    dt = cfg.simulation.dt
    n_sub = round(duration / dt)
    code = lay.POLICY_CODES[policy.kind]
    actions = np.zeros(1, np.int64)
    every = lookup == "substep"
    full = lay.RECORD.zeros(n_sub)
    dummy = lay.RECORD.zeros(1)
    gains = regulator_gains(cfg)
    rows, traces = [], {}

    def secs(k: int) -> float | None:
        return None if k < 0 else round(k * dt, 9)

    for i, q in enumerate(starts):
        record = i in traced
        seq = np.random.SeedSequence([ev.seed, 1, i])

        def run(n: int, rec: np.ndarray, record: bool, q=q, seq=seq) -> tuple:
            st = np.array([q[0], q[1], 0.0, 0.0, 0.0, 0.0])
            rng = np.random.Generator(np.random.PCG64(seq))
            out = kernels.rollout(p, st, n, code, guide, policy.action, actions, every, rng,
                                  rec, record)
            return out, st

        (status, fc, rc, sa, peak, last, _, nsim), st = run(n_sub, full if record else dummy,
                                                             record)
        hand = None
        rec_out = full[:nsim].copy() if record else None
        handover_k = -1
        if hold_force is not None and sa >= 0 and status == lay.OK and sa + 1 < n_sub:
            handover_k = sa + 1
            (status, *_), st = run(handover_k, full, True)
            f0 = float(full[sa, lay.R_FX])
            phase2 = lay.RECORD.zeros(n_sub - handover_k)
            status, n2 = kernels.regulate(p, st, n_sub - handover_k, handover_k, hold_force,
                                          gains, f0, phase2, True)
            both = np.concatenate([full[:handover_k], phase2[:n2]])
            force = np.hypot(both[:, lay.R_FX], both[:, lay.R_FY])
            peak, last = float(force.max()), float(force[-1])
            hand = handover_metrics(cfg, phase2[:n2], hold_force, f0)
            if record:
                rec_out = both
        if status != lay.OK:
            outcome = "blown_up"
        elif sa >= 0:
            outcome = "success"
        elif rc >= 0:
            outcome = "recess_no_hold"
        elif fc >= 0:
            outcome = "stage1_only"
        else:
            outcome = "no_contact"
        x0, y0 = forward_kinematics(cfg.arm, q)
        rows.append(StartResult(
            index=i, q0=(float(q[0]), float(q[1])), tool0=(float(x0), float(y0)),
            outcome=outcome, first_contact_s=secs(fc), recess_s=secs(rc), success_s=secs(sa),
            peak_force_n=float(peak), final_force_n=float(last), handover=hand))
        if record and rec_out is not None:
            traces[i] = Trace(start_index=i, record=rec_out, events={
                "first_contact_s": secs(fc), "recess_s": secs(rc), "success_s": secs(sa),
                "handover_s": secs(handover_k)})
    return EvaluationResult(policy=policy, duration_s=n_sub * dt, lookup=lookup,
                            evaluation_seed=seed, hold_force_n=hold_force,
                            starts=tuple(rows), traces=traces)


def eval_name(policy: Policy, *, start: tuple[float, float] | None = None,
              lookup: str = "step", hold_force: float | None = None) -> str:
    """Default folder name under ``eval/``: ``greedy``, ``constant+0deg-start1_1``, ..."""
    name = policy.slug
    if start is not None:
        name += f"-start{start[0]:g}_{start[1]:g}"
    if lookup == "substep":
        name += "-substep"
    if hold_force is not None:
        name += f"-hold{hold_force:g}N"
    return name


def write_evaluation(folder: Path, results: list[EvaluationResult],
                     extra: dict[str, Any] | None = None) -> Path:
    """Write ``summary.json`` (main result first, then baselines) and ``starts.csv`` per policy.

    Every file is written atomically.  Returns the folder.
    """
    from forcerl_cli.io.storage import write_text_atomic

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    main, *baselines = results
    summary = (extra or {}) | main.summary() | {"baselines": [b.summary() for b in baselines]}
    write_text_atomic(folder / "summary.json", json.dumps(summary, indent=2) + "\n")
    for r in results:
        name = "starts.csv" if r is main else f"starts-{r.policy.slug}.csv"
        rows = [s.row() for s in r.starts]
        buf = io.StringIO()
        w = csv.DictWriter(buf, fieldnames=list(rows[0]), lineterminator="\n")
        w.writeheader()
        for row in rows:
            w.writerow({k: "" if v is None else v for k, v in row.items()})
        write_text_atomic(folder / name, buf.getvalue())
    return folder


def format_table(results: list[EvaluationResult], labels: list[str] | None = None) -> str:
    """The terminal table: success with its 95 % interval, times, forces, failure counts."""
    head = ("policy", "success", "95% CI", "t_success", "peak F", "no contact", "stage 1 only",
            "recess, no hold", "blown up")
    lines = []
    for k, r in enumerate(results):
        s = r.summary()
        lo, hi = s["success_ci95"]
        t = s["median_time_to_success_s"]
        c = s["outcomes"]
        lines.append((
            labels[k] if labels else r.policy.name,
            f"{s['successes']}/{s['n_starts']} {s['success_rate']:.1%}",
            f"{lo:.1%}-{hi:.1%}", "-" if t is None else f"{t:.2f} s",
            f"{s['median_peak_force_n']:.1f} N", str(c["no_contact"]), str(c["stage1_only"]),
            str(c["recess_no_hold"]), str(c["blown_up"])))
    widths = [max(len(h), *(len(row[i]) for row in lines)) for i, h in enumerate(head)]
    fmt = "  ".join(f"{{:<{w}}}" if i == 0 else f"{{:>{w}}}" for i, w in enumerate(widths))
    out = [fmt.format(*head), fmt.format(*("-" * w for w in widths))]
    out += [fmt.format(*row) for row in lines]
    return "\n".join(out)


def action_angle_deg(a: int, n_actions: int) -> float:
    """Direction of action ``a`` [deg]."""
    return math.degrees(action_angle(a, n_actions))


__all__ = ["BASELINES", "OUTCOMES", "EvaluationResult", "HandoverMetrics", "Policy",
           "StartResult", "Trace", "evaluate", "evaluation_starts", "parse_policy",
           "reference_regulate", "write_evaluation"]
