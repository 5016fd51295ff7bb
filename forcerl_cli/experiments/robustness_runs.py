"""``forcerl robustness`` as a library call: runs or seed groups under a perturbation suite.

Each target (a run folder, or a seed group: every seed, then the mean with a 95 %
t-interval and the worst seed) is evaluated under every condition of the suite
(``evaluation.robustness.evaluate_suite``: nominal, each level, each fixed combination, all
at once), the suite first checked against every run's experiment.  ``Budget`` sets the
starts, horizon and evaluation seed of every run at once.  The result is written as
``summary.json``, ``table.md`` and one figure ``success_vs_level.png`` (success against
level, one panel per factor and one of the combinations, one line per target, the worst
seed marked) into ``<target>/robustness/<suite>/`` for a single target, or into ``out_dir``
for several.
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from forcerl_cli.config import ExperimentConfig
from forcerl_cli.errors import EvaluationError
from forcerl_cli.evaluation.robustness import (
    ConditionResult,
    EnvEvaluator,
    Evaluator,
    Suite,
    TableEvaluator,
    check_suite,
    evaluate_suite,
    load_suite,
)
from forcerl_cli.evaluation.stats import mean_t_interval, wilson_interval
from forcerl_cli.experiments.eval_request import on_engine
from forcerl_cli.io import storage
from forcerl_cli.runs.groups import group_runs, is_group


@dataclass(frozen=True, slots=True)
class Budget:
    """The test budget of every condition, when not each run's own: ``n_starts``
    (``evaluation.starts``), ``duration`` [s] (``evaluation.duration``) and ``eval_seed``
    (``evaluation.seed``: other starts, e.g. held out from those settings were chosen on);
    ``engine``, the physics engine to test on (``simulation.engine``: a policy trained on one
    engine tested on the other, docs/engines.md)."""

    n_starts: int | None = None
    duration: float | None = None
    eval_seed: int | None = None
    engine: str | None = None

    def __post_init__(self) -> None:
        checks = (("n_starts", self.n_starts, lambda v: isinstance(v, int) and v >= 1,
                   "must be an integer >= 1"),
                  ("duration", self.duration, lambda v: math.isfinite(v) and v > 0,
                   "must be > 0 [s]"),
                  ("eval_seed", self.eval_seed, lambda v: isinstance(v, int) and v >= 0,
                   "must be an integer >= 0"))
        for name, value, ok, allowed in checks:
            if value is not None and not ok(value):
                raise EvaluationError(f"{name} = {value!r}: {allowed}", field=name)

    def apply(self, cfg: ExperimentConfig) -> ExperimentConfig:
        cfg = on_engine(cfg, self.engine)
        given = {"starts": self.n_starts, "duration": self.duration, "seed": self.eval_seed}
        given = {k: v for k, v in given.items() if v is not None}
        if not given:
            return cfg
        return dataclasses.replace(cfg, evaluation=dataclasses.replace(cfg.evaluation,
                                                                       **given))


@dataclass(frozen=True, slots=True)
class Column:
    """One target's results: per condition, the success rate and its 95 % interval, each
    seed's rate and the worst seed."""

    label: str
    conditions: list[dict[str, Any]]
    seeds: int


@dataclass(frozen=True, slots=True)
class Target:
    """A run folder or seed group, its runs loaded: (seed, config, evaluator) per run."""

    path: Path
    runs: list[tuple[int, ExperimentConfig, Evaluator]]


def _load_policy(run: Path, budget: Budget, trust_pickles: bool = False
                 ) -> tuple[ExperimentConfig, Evaluator]:
    """A table run's guide (compiled path) or an SB3 run's model (through the env; an older
    run's pickles only with ``trust_pickles``)."""
    from forcerl_cli.learners import qtable, sb3_files

    if sb3_files.is_sb3_run(run):
        cfg, info = sb3_files.load_sb3_run(run, trust_pickles)
        model = sb3_files.load_model(run, cfg, info)
        return budget.apply(cfg), EnvEvaluator(model, cfg.learning.observation)
    cfg, agent, _ = qtable.load_run(run)
    return budget.apply(cfg), TableEvaluator(agent.guide)


def load_target(target: Path, budget: Budget = Budget(), trust_pickles: bool = False
                ) -> Target:
    """Every run of ``target`` (a run, or each seed of a group in seed order)."""
    target = Path(target)
    runs = group_runs(target)[1] if is_group(target) else [target]
    loaded = []
    for run in runs:
        cfg, policy = _load_policy(run, budget, trust_pickles)
        loaded.append((cfg.seed, cfg, policy))
    return Target(target, loaded)


def evaluate_target(target: Target, suite: Suite, label: str | None = None,
                    runner: Callable[..., list[ConditionResult]] = evaluate_suite) -> Column:
    """A run (Wilson intervals) or a seed group (mean of seeds, t-intervals), with the
    worst seed of each condition (the lowest seed number among equals).  ``runner(cfg,
    policy, suite)`` evaluates one run's policy under the suite (a spatial run's:
    ``evaluation.spatial.evaluate_spatial_suite``)."""
    per_run = [runner(cfg, policy, suite) for _, cfg, policy in target.runs]
    seeds = [seed for seed, _, _ in target.runs]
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
        worst = min(range(len(rates)), key=lambda j: (rates[j], seeds[j]))
        conds.append({"factor": c.factor, "level": c.level, "kind": c.kind,
                      "levels": c.levels, "success_rate": mean, "ci95": [lo, hi],
                      "per_seed": rates, "seeds": seeds,
                      "worst": {"seed": seeds[worst], "success_rate": rates[worst]},
                      "starts": c.n, "outcomes": outcomes})
    return Column(label or target.runs[0][1].name, conds, len(per_run))


def condition_label(row: dict[str, Any]) -> str:
    """A condition's row name: ``wall_tilt = -5``, ``nominal``, a combination's name."""
    return row["factor"] if row["level"] is None else f"{row['factor']} = {row['level']:g}"


def _cell(col: Column, i: int) -> str:
    c = col.conditions[i]
    text = (f"{100 * c['success_rate']:.1f} % ({100 * c['ci95'][0]:.0f}-"
            f"{100 * c['ci95'][1]:.0f})")
    if col.seeds > 1:
        text += f", worst {100 * c['worst']['success_rate']:.1f} % (seed {c['worst']['seed']})"
    return text


def format_table(columns: list[Column]) -> str:
    """Per condition, each column's success (95 % interval); for a group the mean of its
    seeds and the worst seed.  The combinations' levels follow the table."""
    head = "| condition | " + " | ".join(c.label for c in columns) + " |"
    lines = [head, "|---|" + "---|" * len(columns)]
    for i, c in enumerate(columns[0].conditions):
        cells = [_cell(col, i) for col in columns]
        lines.append(f"| {condition_label(c)} | " + " | ".join(cells) + " |")
    combos = [c for c in columns[0].conditions if c["kind"] == "combination"]
    if combos:
        lines.append("")
        lines += [f"{c['factor']}: " + ", ".join(f"{k} = {v:g}" for k, v in c["levels"].items())
                  for c in combos]
    return "\n".join(lines)


def run_robustness(targets: list[Path], suite_path: Path | None = None,
                   out_dir: Path | None = None, budget: Budget = Budget(),
                   trust_pickles: bool = False) -> tuple[dict[str, Any], str, Path]:
    """Evaluate every target; write the summary, table and figure; return them.  The suite
    is checked against every run's experiment before any is evaluated."""
    check_targets(targets)
    suite = load_suite(suite_path)
    loaded = [load_target(t, budget, trust_pickles) for t in targets]
    return robustness_of(loaded, suite, out_dir, budget)


def check_targets(targets: list[Path]) -> None:
    """At least one target, each an existing folder."""
    if not targets:
        raise EvaluationError("robustness: give at least one run folder or seed group")
    for t in targets:
        if not Path(t).is_dir():
            raise EvaluationError(f"{t}: no such run folder or seed group")


def robustness_of(loaded: list[Target], suite: Suite, out_dir: Path | None = None,
                  budget: Budget = Budget(),
                  runner: Callable[..., list[ConditionResult]] = evaluate_suite
                  ) -> tuple[dict[str, Any], str, Path]:
    """The loaded targets under ``suite`` (``runner``: ``evaluate_target``'s), written as
    ``run_robustness`` writes them."""
    from forcerl_cli.viz.robustness_figure import success_vs_level

    targets = [t.path for t in loaded]
    for target in loaded:
        for _, cfg, _ in target.runs:
            check_suite(cfg, suite)
    columns = [evaluate_target(t, suite, runner=runner) for t in loaded]
    labels = [c.label for c in columns]
    if len(set(labels)) < len(labels):
        columns = [Column(f"{c.label} ({Path(t).name})", c.conditions, c.seeds)
                   for c, t in zip(columns, targets, strict=True)]
    name = suite.name if budget.engine is None else f"{suite.name}-{budget.engine}"
    if out_dir is None:
        out_dir = (Path(targets[0]) / "robustness" / name if len(targets) == 1
                   else Path("runs") / "robustness" / f"{storage.now()}-{name}")
    out_dir.mkdir(parents=True, exist_ok=True)
    summary = {"suite": suite.name, "factors": {k: list(v) for k, v in suite.factors.items()},
               "combinations": {k: dict(v) for k, v in suite.combinations.items()},
               "targets": [str(t) for t in targets],
               **({} if budget.engine is None else {"engine": budget.engine}),
               "columns": [{"label": c.label, "seeds": c.seeds, "conditions": c.conditions}
                           for c in columns]}
    table = format_table(columns)
    storage.write_text_atomic(out_dir / "summary.json", json.dumps(summary, indent=2) + "\n")
    storage.write_text_atomic(out_dir / "table.md", table + "\n")
    success_vs_level(summary, out_dir / "success_vs_level.png")
    return summary, table, out_dir
