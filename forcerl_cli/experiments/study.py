"""Studies: several experiments (or ablations of one) trained and evaluated over seeds.

Each entry is an experiment file with optional overrides, written ``FILE`` or
``FILE:key=value,key=value`` (a preset name such as ``thesis`` works for FILE).  The cells
(``study_cells``: every entry x seed, trained and evaluated by one worker) give one row
per entry: mean success with a 95 % t-interval over seeds, episodes, simulated training
time, wall time and the learning speed (``learning_speed``); this module parses the
entries and formats the rows.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from forcerl_cli.config import ExperimentConfig, load_experiment, resolve_experiment
from forcerl_cli.errors import ConfigError


@dataclass(frozen=True, slots=True)
class StudyEntry:
    label: str
    path: Path
    overrides: tuple[str, ...]

    def config(self) -> ExperimentConfig:
        return load_experiment(self.path, self.overrides)


def parse_entry(text: str) -> StudyEntry:
    """``'experiments/fast.yaml:learning.velocity_bins=0'`` -> a labelled entry."""
    file, _, rest = text.partition(":")
    path = resolve_experiment(file)
    if not path.exists():
        raise ConfigError(f"study entry {text!r}: no such experiment file {file!r}")
    overrides = tuple(o for o in rest.split(",") if o) if rest else ()
    label = path.stem + (f" [{', '.join(overrides)}]" if overrides else "")
    return StudyEntry(label, path, overrides)


THRESHOLDS = (0.5, 0.8, 0.95)
"""greedy success levels whose first episode the study reports"""


def with_eval_overrides(entries: list[StudyEntry], eval_every: int | None,
                        eval_starts: int | None) -> list[StudyEntry]:
    """The entries with ``--eval-every`` / ``--eval-starts`` as overrides (labels unchanged)."""
    import dataclasses

    extra = tuple(f"evaluation.{k}={v}" for k, v in (("eval_every", eval_every),
                                                     ("eval_starts", eval_starts))
                  if v is not None)
    return [dataclasses.replace(e, overrides=e.overrides + extra) for e in entries]


def study_eval_every(n: int) -> int:
    """The study's default evaluation interval: 20 points per run (the curves and the
    episodes-to-threshold need more points than a single run's default of 10)."""
    return max(1, n // 20)


def group_curves(group: Path) -> list[dict[str, Any]]:
    """The evaluation-during-training curve (``evaluations.csv``) of every seed of a group."""
    from forcerl_cli.runs.evaluations import read_evaluations
    from forcerl_cli.runs.groups import group_runs

    _, runs = group_runs(group)
    return [read_evaluations(r) for r in runs]


def learning_speed(curves: list[dict[str, Any]], final: list[float]) -> dict[str, Any]:
    """Episodes (and env steps) to first reach each of ``THRESHOLDS`` greedy success, per
    seed and aggregated (mean with a t-interval when every seed reached it; the IQM with a
    bootstrap interval), the IQM of the final success, and the mean curve.  ``curves`` are
    the seeds' evaluation-during-training columns (``episode``, ``env_steps``,
    ``success_rate``)."""
    from forcerl_cli.evaluation.stats import (
        bootstrap_interval,
        first_reaching,
        interquartile_mean,
        mean_t_interval,
    )
    out: dict[str, Any] = {"success_iqm": interquartile_mean(final),
                           "success_iqm_ci95": _finite(bootstrap_interval(final))}
    for level in THRESHOLDS:
        key = f"to_{round(100 * level)}"
        for unit, col in (("episodes", "episode"), ("env_steps", "env_steps")):
            per = [first_reaching(c[col], c["success_rate"], level) for c in curves]
            mean, lo, hi = mean_t_interval(per) if all(math.isfinite(v) for v in per) \
                else (math.inf, math.nan, math.nan)
            out[f"{unit}_{key}"] = {  # None: never reached (or undefined), strict JSON
                "per_seed": _finite(per), "reached": sum(math.isfinite(v) for v in per),
                "mean": _finite([mean])[0], "mean_ci95": _finite([lo, hi]),
                "iqm": _finite([interquartile_mean(per)])[0],
                "iqm_ci95": _finite(bootstrap_interval(per))}
    m = min((len(c["episode"]) for c in curves), default=0)
    out["curve"] = {
        "episode": [float(sum(c["episode"][i] for c in curves) / len(curves)) for i in range(m)],
        "success_mean": [float(sum(c["success_rate"][i] for c in curves) / len(curves))
                         for i in range(m)],
        "success_per_seed": [[float(v) for v in c["success_rate"][:m]] for c in curves]}
    return out


def _finite(values: Any) -> list[float | None]:
    """inf (never reached) and nan (undefined: too few seeds) as None (strict JSON)."""
    return [float(v) if math.isfinite(v) else None for v in values]


def _num(v: float | None) -> str:
    return "never" if v is None or not math.isfinite(v) else f"{v:,.0f}"


def _cell(d: dict[str, Any]) -> str:
    """``IQM (low-high)`` or ``IQM never``, and how many seeds got there when not all."""
    n, k = len(d["per_seed"]), d["reached"]
    lo, hi = d["iqm_ci95"]
    if d["iqm"] is None:
        return f"IQM never ({k}/{n} seeds reached it)"
    text = _num(d["iqm"])
    if lo is not None or hi is not None:
        text += f" ({_num(lo)}-{_num(hi)})"
    return text + (f" ({k}/{n} seeds reached it)" if k < n else "")


def format_speed(rows: list[dict[str, Any]]) -> str:
    """Episodes to first reach 50 / 80 / 95 % greedy success: IQM over seeds with its
    bootstrap interval (and the seeds that reached it), and the IQM of the final success."""
    head = ("| experiment | final success, IQM (95 % bootstrap) | episodes to 50 % | to 80 % "
            "| to 95 % | env steps to 95 % |")
    lines = [head, "|---|---|---|---|---|---|"]
    for r in rows:
        lo, hi = r["success_iqm_ci95"]
        cells = [f"{r['success_iqm']:.1%}" + ("" if lo is None else f" ({lo:.1%}-{hi:.1%})")]
        cells += [_cell(r[f"episodes_{key}"]) for key in ("to_50", "to_80", "to_95")]
        cells.append(_cell(r["env_steps_to_95"]))
        lines.append(f"| {r['label']} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def format_rows(rows: list[dict[str, Any]]) -> str:
    """The comparison table as Markdown (pastes into the README)."""
    from forcerl_cli.runs.folder import RunStatus

    head = ("| experiment | success, mean of seeds | 95 % interval | episodes | "
            "simulated time per run | train time per run | wall time |")
    lines = [head, "|---|---|---|---|---|---|---|"]
    for r in rows:
        if r.get("status") == RunStatus.INTERRUPTED:
            done = r["episodes_done_per_seed"]
            lines.append(f"| {r['label']} | interrupted | - | {min(done):,}-{max(done):,} of "
                         f"{r['episodes']:,} (per seed: {', '.join(map(str, done))}) | - | - "
                         f"| {r['wall_seconds']:.1f} s |")
            continue
        lo, hi = r["success_ci95"]
        lines.append(
            f"| {r['label']} | {r['success_mean']:.1%} | {lo:.1%}-{hi:.1%} | {r['episodes']:,} "
            f"| {r['simulated_seconds']:,.0f} s | {r['train_seconds_per_seed']:.2f} s "
            f"| {r['wall_seconds']:.1f} s |")
    return "\n".join(lines)
