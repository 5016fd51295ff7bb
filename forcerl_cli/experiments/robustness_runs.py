"""``forcerl robustness`` as a library call: runs or seed groups under a perturbation suite.

Each target (a run folder, or a seed group: every seed, then the mean with a 95 %
t-interval) is evaluated under every condition of the suite
(``evaluation.robustness.evaluate_suite``).  The result is written as ``summary.json``,
``table.md`` and one figure ``success_vs_level.png`` (success against level, one panel per
factor, one line per target) into ``<target>/robustness/<suite>/`` for a single target, or
into ``out_dir`` for several.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from forcerl_cli.errors import EvaluationError
from forcerl_cli.evaluation.robustness import (
    ConditionResult,
    EnvEvaluator,
    Suite,
    TableEvaluator,
    evaluate_suite,
    load_suite,
)
from forcerl_cli.evaluation.stats import mean_t_interval, wilson_interval
from forcerl_cli.io import storage
from forcerl_cli.runs.groups import group_runs, is_group


@dataclass(frozen=True, slots=True)
class Column:
    """One target's results: per condition, the success rate and its 95 % interval."""

    label: str
    conditions: list[dict[str, Any]]
    seeds: int


def _load_policy(run: Path):  # -> (cfg, evaluator)
    """A table run's guide (compiled path) or an SB3 run's model (through the env)."""
    from forcerl_cli.learners import qtable, sb3_files

    if sb3_files.is_sb3_run(run):
        cfg, info = sb3_files.load_sb3_run(run)
        model = sb3_files.load_model(run, cfg, info)
        return cfg, EnvEvaluator(model, cfg.learning.observation)
    cfg, agent, _ = qtable.load_run(run)
    return cfg, TableEvaluator(agent.guide)


def evaluate_target(target: Path, suite: Suite, label: str | None = None) -> Column:
    """A run (Wilson intervals) or a seed group (mean of seeds, t-intervals)."""
    target = Path(target)
    runs = group_runs(target)[1] if is_group(target) else [target]
    per_run: list[list[ConditionResult]] = []
    names = []
    for run in runs:
        cfg, policy = _load_policy(run)
        names.append(cfg.name)
        per_run.append(evaluate_suite(cfg, policy, suite))
    conds = []
    for i, c in enumerate(per_run[0]):
        rates = [r[i].rate for r in per_run]
        outcomes: dict[str, int] = {}
        for r in per_run:
            for k, v in r[i].outcomes.items():
                outcomes[k] = outcomes.get(k, 0) + v
        if len(per_run) == 1:
            mean = rates[0]
            lo, hi = wilson_interval(c.successes, c.n)
        else:
            mean, lo, hi = mean_t_interval(rates)
            lo, hi = max(0.0, lo), min(1.0, hi)
        conds.append({"factor": c.factor, "level": c.level, "success_rate": mean,
                      "ci95": [lo, hi], "per_seed": rates, "starts": c.n,
                      "outcomes": outcomes})
    return Column(label or names[0], conds, len(per_run))


def format_table(columns: list[Column]) -> str:
    head = "| condition | " + " | ".join(c.label for c in columns) + " |"
    lines = [head, "|---|" + "---|" * len(columns)]
    for i, c in enumerate(columns[0].conditions):
        name = c["factor"] if c["level"] is None else f"{c['factor']} = {c['level']:g}"
        cells = [f"{100 * col.conditions[i]['success_rate']:.1f} % "
                 f"({100 * col.conditions[i]['ci95'][0]:.0f}-"
                 f"{100 * col.conditions[i]['ci95'][1]:.0f})" for col in columns]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def run_robustness(targets: list[Path], suite_path: Path | None = None,
                   out_dir: Path | None = None) -> tuple[dict[str, Any], str, Path]:
    """Evaluate every target; write the summary, table and figure; return them."""
    from forcerl_cli.viz.robustness_figure import success_vs_level

    if not targets:
        raise EvaluationError("robustness: give at least one run folder or seed group")
    for t in targets:
        if not Path(t).is_dir():
            raise EvaluationError(f"{t}: no such run folder or seed group")
    suite = load_suite(suite_path)
    columns = [evaluate_target(t, suite) for t in targets]
    labels = [c.label for c in columns]
    if len(set(labels)) < len(labels):
        columns = [Column(f"{c.label} ({Path(t).name})", c.conditions, c.seeds)
                   for c, t in zip(columns, targets, strict=True)]
    if out_dir is None:
        out_dir = (Path(targets[0]) / "robustness" / suite.name if len(targets) == 1
                   else Path("runs") / "robustness" / f"{storage.now()}-{suite.name}")
    out_dir.mkdir(parents=True, exist_ok=True)
    summary = {"suite": suite.name, "factors": {k: list(v) for k, v in suite.factors.items()},
               "targets": [str(t) for t in targets],
               "columns": [{"label": c.label, "seeds": c.seeds, "conditions": c.conditions}
                           for c in columns]}
    table = format_table(columns)
    storage.write_text_atomic(out_dir / "summary.json", json.dumps(summary, indent=2) + "\n")
    storage.write_text_atomic(out_dir / "table.md", table + "\n")
    success_vs_level(summary, out_dir / "success_vs_level.png")
    return summary, table, out_dir
