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
from forcerl_cli.evaluation.handover import (
    HandoverMetrics,
    hand_over,
    handover_metrics,
    reference_regulate,
    regulator_gains,
)
from forcerl_cli.evaluation.options import chosen_starts, horizon
from forcerl_cli.evaluation.outcomes import OUTCOME_TEXT, OUTCOMES
from forcerl_cli.evaluation.policies import (
    BASELINES,
    Policy,
    action_angle_deg,
    check_guide,
    parse_policy,
)
from forcerl_cli.evaluation.results import (
    EvaluationResult,
    StartResult,
    Trace,
    seconds,
    start_result,
)
from forcerl_cli.evaluation.starts import THESIS_START, check_start, parse_start
from forcerl_cli.sim import layouts as lay
from forcerl_cli.sim.compiled import CompiledRollout, evaluation_starts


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
    n_sub, lookup = horizon(cfg, duration, lookup, hold_force)
    guide = check_guide(cfg, policy, guide)
    starts, seed = chosen_starts(cfg, starts, n_starts)
    traced = set(range(len(starts))) if trace == "all" else set(trace)
    sim = CompiledRollout(cfg, lay.POLICY_CODES[policy.kind], guide, n_sub, lookup,
                          policy.action)
    rows, traces = [], {}
    for i, q in enumerate(starts):
        sr, tr = _test_start(sim, i, q, hold_force, keep=i in traced)
        rows.append(sr)
        if on_start is not None:
            on_start(sr, tr)
        elif tr is not None:
            traces[i] = tr
    return EvaluationResult(policy=policy, duration_s=n_sub * cfg.simulation.dt,
                            lookup=lookup, evaluation_seed=seed, hold_force_n=hold_force,
                            starts=tuple(rows), traces=traces)


def _test_start(sim: CompiledRollout, i: int, q: np.ndarray, hold_force: float | None, *,
                keep: bool) -> tuple[StartResult, Trace | None]:
    """Start number ``i``: the rollout, handed over at success to the force regulator with
    ``hold_force``; its trace when ``keep``."""
    cfg, hand = sim.cfg, hold_force is not None
    ro = sim.run(i, q, record=keep or hand, stop_at_success=hand)
    s = ro.summary
    status, peak, last, record = s.status, s.peak_force, s.final_force, ro.record
    metrics, handover_k = None, -1
    if hold_force is not None and s.status == lay.OK and s.success >= 0 and s.substeps < sim.n:
        assert record is not None
        handover_k = s.substeps  # the substep after success
        f0 = float(record["fx"][s.success])
        status, phase2 = hand_over(cfg, sim.arm, ro.state, handover_k, sim.n - handover_k,
                                   hold_force, f0)
        record = record.then(phase2)
        force = np.hypot(record["fx"], record["fy"])
        peak, last = float(force.max()), float(force[-1])
        metrics = handover_metrics(cfg, phase2, hold_force, f0)
    sr = start_result(cfg, i, q, blown_up=status != lay.OK, first_contact=s.first_contact,
                      recess=s.recess, success=s.success, peak=peak, last=last,
                      handover=metrics)
    if not keep:
        return sr, None
    assert record is not None
    events = {"first_contact_s": sr.first_contact_s, "recess_s": sr.recess_s,
              "success_s": sr.success_s, "handover_s": seconds(cfg, handover_k)}
    return sr, Trace(start_index=i, record=record, events=events)


def eval_name(policy: Policy, *, start: tuple[float, float] | None = None,
              lookup: str = "step", hold_force: float | None = None,
              n_starts: int | None = None, duration: float | None = None) -> str:
    """Default folder name under ``eval/``: ``greedy``, ``constant+0deg-start1_1``,
    ``greedy-starts7-0.5s``, ...: an evaluation on other starts or for another duration
    than the experiment's (``n_starts``, ``duration``: None for the experiment's) is
    named apart, so it never replaces the protocol's result."""
    name = policy.slug
    if start is not None:
        name += f"-start{start[0]:g}_{start[1]:g}"
    if n_starts is not None:
        name += f"-starts{n_starts}"
    if duration is not None:
        name += f"-{duration:g}s"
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
