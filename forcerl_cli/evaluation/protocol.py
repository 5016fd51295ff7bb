"""The test simulation: a policy drives the arm from fixed starts (``docs/model.md``,
section "Evaluation protocol").

``evaluate`` simulates every start once with the compiled rollout (``sim.compiled``), classifies
its outcome (``outcomes``) and, with ``hold_force``, hands over at success to the force
regulator, continuing from the state the rollout stopped in (``handover``).  It returns an
``EvaluationResult`` (``results``).  This module is the evaluation's public face: the
names below are the ones to import.  It does no IO except ``write_evaluation``.
"""

from __future__ import annotations

import csv
import io
import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from forcerl_cli.config import ExperimentConfig
from forcerl_cli.errors import EvaluationError
from forcerl_cli.evaluation.handover import (
    HandoverMetrics,
    hand_over,
    handover_metrics,
    reference_regulate,
    regulator_gains,
)
from forcerl_cli.evaluation.outcomes import OUTCOME_TEXT, OUTCOMES, classify
from forcerl_cli.evaluation.policies import (
    BASELINES,
    Policy,
    action_angle_deg,
    check_guide,
    parse_policy,
)
from forcerl_cli.evaluation.results import EvaluationResult, StartResult, Trace
from forcerl_cli.evaluation.starts import THESIS_START, check_start, parse_start
from forcerl_cli.sim import layouts as lay
from forcerl_cli.sim.compiled import CompiledRollout, evaluation_starts
from forcerl_cli.sim.model import forward_kinematics


def evaluate(cfg: ExperimentConfig, policy: Policy, *, guide: np.ndarray | None = None,
             starts: np.ndarray | None = None, n_starts: int | None = None,
             duration: float | None = None, lookup: str | None = None,
             hold_force: float | None = None, trace: tuple[int, ...] | str = (),
             on_start: Callable[[StartResult, Trace | None], None] | None = None
             ) -> EvaluationResult:
    """Run the test simulation of ``policy`` from every start.

    Parameters
    ----------
    guide : flat guide table, shape (n_states,), needed by the greedy policy.
    starts : given starts, shape (n, 2) [rad]; default ``n_starts`` random starts.
    duration, lookup : default ``evaluation.duration`` [s] and ``evaluation.lookup``.
    hold_force : regulate the contact force to this value after success [N].
    trace : start indices whose full record is kept, or ``"all"``.
    on_start : called with every start's ``StartResult`` and ``Trace`` (None if untraced)
        as soon as the start is simulated; the traces then go there only (the result keeps
        none), so ``trace="all"`` holds one start's record at a time.
    """
    ev = cfg.evaluation
    duration = ev.duration if duration is None else duration
    lookup = ev.lookup if lookup is None else lookup
    if lookup not in ("step", "substep"):
        raise EvaluationError(f"lookup = {lookup!r}: must be step or substep")
    if not duration > 0:
        raise EvaluationError(f"duration = {duration!r}: must be > 0 [s]")
    if hold_force is not None and not 0 < hold_force <= ev.hold_force_limit:
        raise EvaluationError(f"hold_force = {hold_force!r}: must be in (0, "
                              f"evaluation.hold_force_limit = {ev.hold_force_limit:g}] [N]")
    guide = check_guide(cfg, policy, guide)
    seed: int | None = None
    if starts is None:
        seed = ev.seed
        starts = evaluation_starts(cfg, ev.starts if n_starts is None else n_starts)
    starts = np.asarray(starts, dtype=np.float64).reshape(-1, 2)
    for q1, q2 in starts:
        check_start(cfg, (float(q1), float(q2)))
    traced = set(range(len(starts))) if trace == "all" else set(trace)

    dt = cfg.simulation.dt
    n_sub = round(duration / dt)
    sim = CompiledRollout(cfg, lay.POLICY_CODES[policy.kind], guide, n_sub, lookup,
                          policy.action)
    hand = hold_force is not None
    rows, traces = [], {}

    def secs(k: int) -> float | None:
        return None if k < 0 else round(k * dt, 9)

    for i, q in enumerate(starts):
        keep = i in traced
        ro = sim.run(i, q, record=keep or hand, stop_at_success=hand)
        s = ro.summary
        status, peak, last, record = s.status, s.peak_force, s.final_force, ro.record
        metrics, handover_k = None, -1
        if hand and s.status == lay.OK and s.success >= 0 and s.substeps < n_sub:
            handover_k = s.substeps  # the substep after success
            f0 = float(record["fx"][s.success])
            status, phase2 = hand_over(cfg, sim.arm, ro.state, handover_k, n_sub - handover_k,
                                       hold_force, f0)
            record = record.then(phase2)
            force = np.hypot(record["fx"], record["fy"])
            peak, last = float(force.max()), float(force[-1])
            metrics = handover_metrics(cfg, phase2, hold_force, f0)
        outcome = classify(blown_up=status != lay.OK, success=s.success >= 0,
                           recess=s.recess >= 0, contact=s.first_contact >= 0)
        x0, y0 = forward_kinematics(cfg.arm, q)
        rows.append(StartResult(
            index=i, q0=(float(q[0]), float(q[1])), tool0=(float(x0), float(y0)),
            outcome=outcome, first_contact_s=secs(s.first_contact), recess_s=secs(s.recess),
            success_s=secs(s.success), peak_force_n=float(peak), final_force_n=float(last),
            handover=metrics))
        tr = None
        if keep:
            tr = Trace(start_index=i, record=record, events={
                "first_contact_s": secs(s.first_contact), "recess_s": secs(s.recess),
                "success_s": secs(s.success), "handover_s": secs(handover_k)})
        if on_start is not None:
            on_start(rows[-1], tr)
        elif tr is not None:
            traces[i] = tr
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


def evaluation_summary(results: list[EvaluationResult],
                       extra: dict[str, Any] | None = None) -> dict[str, Any]:
    """The JSON summary: ``extra``, the main result (first), then ``baselines``."""
    main, *baselines = results
    return (extra or {}) | main.summary() | {"baselines": [b.summary() for b in baselines]}


def write_evaluation(folder: Path, results: list[EvaluationResult],
                     extra: dict[str, Any] | None = None, trace: Any = None) -> Path:
    """Write ``summary.json`` (main result first, then baselines) and ``starts.csv`` per policy.

    Every file is written atomically, and as a unit: the previous summary and trace go
    first, ``summary.json`` comes last, so a killed evaluation never leaves a summary that
    disagrees with the files beside it.  ``trace``, an open ``io.trace_sinks.EvalTraceWriter``
    writing ``eval.mcap`` of this folder, is closed (renamed to its final name) after the
    old files are gone and before the new summary.  Returns the folder.
    """
    import contextlib

    from forcerl_cli.io.lock import sweep_stale_temporaries
    from forcerl_cli.io.storage import os_error, write_text_atomic

    folder = Path(folder)
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise os_error(folder, exc, "cannot create the folder") from None
    sweep_stale_temporaries(folder)
    for old in ("summary.json", "eval.mcap"):
        with contextlib.suppress(FileNotFoundError):
            (folder / old).unlink()
    main = results[0]
    summary = evaluation_summary(results, extra)
    for r in results:
        name = "starts.csv" if r is main else f"starts-{r.policy.slug}.csv"
        rows = [s.row() for s in r.starts]
        buf = io.StringIO()
        w = csv.DictWriter(buf, fieldnames=list(rows[0]), lineterminator="\n")
        w.writeheader()
        for row in rows:
            w.writerow({k: "" if v is None else v for k, v in row.items()})
        write_text_atomic(folder / name, buf.getvalue())
    if trace is not None:
        trace.close()
    write_text_atomic(folder / "summary.json", json.dumps(summary, indent=2) + "\n")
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



__all__ = ["BASELINES", "OUTCOMES", "OUTCOME_TEXT", "THESIS_START", "EvaluationResult",
           "HandoverMetrics", "Policy", "StartResult", "Trace", "action_angle_deg",
           "check_start", "eval_name", "evaluate", "evaluation_starts", "evaluation_summary",
           "format_table",
           "handover_metrics", "parse_policy", "parse_start", "reference_regulate",
           "regulator_gains", "write_evaluation"]
