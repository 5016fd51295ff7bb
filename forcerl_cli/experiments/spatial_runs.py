"""``forcerl evaluate`` and ``forcerl robustness`` of spatial runs, as library calls.

A spatial run (its ``config.yaml`` has a ``scene`` section: ``learners.spatial_table.
is_spatial_run``) holds a Q-table over 3-D tool bins (``learners.spatial_table``) or an SB3
model (``learners.sb3_files``); ``load_spatial_policy`` turns either into a policy of the
spatial test protocol (``evaluation.spatial``): the table's greedy action in the bin of the
observed tool position and latch (``SpatialTableLearner.greedy_act``), the model's
deterministic ``predict`` (``learners.sb3_model.spatial_act``).

``run_spatial_evaluation`` evaluates a run, a seed group (every seed, the mean with its
95 % t-interval and the worst seed) or a built-in policy on an experiment alone, and writes
``eval/<name>/summary.json`` and ``starts.csv`` as the planar evaluation does
(``evaluation.protocol.write_evaluation``).  ``run_spatial_robustness`` runs a spatial suite
(default ``suites/spatial.yaml``) through the planar robustness machinery
(``experiments.robustness_runs``: the columns, the worst seed, the table, the figure).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from forcerl_cli.config import load_experiment, name_problem
from forcerl_cli.config.spatial import SpatialConfig, is_spatial
from forcerl_cli.errors import CheckpointError, ConfigError, EvaluationError, ForcerlError
from forcerl_cli.evaluation.spatial import (
    ActFor,
    SpatialResult,
    builtin_policy,
    evaluate_spatial_policy,
    evaluate_spatial_suite,
    load_spatial_suite,
)
from forcerl_cli.evaluation.stats import mean_t_interval
from forcerl_cli.experiments.evaluate_runs import (
    EvalContext,
    EvalReport,
    GroupSummary,
    SeedRow,
    mixed_budgets,
    same_physics,
)
from forcerl_cli.experiments.robustness_runs import (
    Budget,
    Target,
    check_targets,
    robustness_of,
)
from forcerl_cli.runs.groups import group_runs, is_group

BASELINES = ("random", "constant:down")
"""the baselines of ``--baselines`` on a spatial experiment: uniform random directions, and
always straight down"""


# -- what is spatial ---------------------------------------------------------------------------
def is_spatial_target(path: Path | None) -> bool:
    """``path`` is a spatial run folder, or a seed group of spatial runs."""
    from forcerl_cli.learners.spatial_table import is_spatial_run

    if path is None or not Path(path).is_dir():
        return False
    if is_group(Path(path)):
        try:
            runs = group_runs(Path(path))[1]
        except CheckpointError:
            return False  # the planar path reports the broken group
        return bool(runs) and is_spatial_run(runs[0])
    return is_spatial_run(Path(path))


def is_spatial_experiment(experiment: Path | str | None) -> bool:
    """``experiment`` (a file or a preset name) is a spatial experiment (errors: the planar
    path's, which loads it again)."""
    if experiment is None:
        return False
    try:
        return is_spatial(load_experiment(experiment))
    except ForcerlError:
        return False  # the planar path reports whatever is wrong with it


# -- policies of runs --------------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class SpatialPolicy:
    """A spatial run's greedy policy: its config, the policy for the protocol
    (``act_for``) and the episodes it trained."""

    cfg: SpatialConfig
    act_for: ActFor
    episodes_done: int


def load_spatial_policy(run: Path, trust_pickles: bool = False) -> SpatialPolicy:
    """The greedy policy of a spatial run folder (a Q-table or an SB3 model), checked."""
    from forcerl_cli.learners import sb3_files, spatial_table
    from forcerl_cli.learners.sb3_model import spatial_act

    run = Path(run)
    if sb3_files.is_sb3_run(run):
        cfg, info = sb3_files.load_sb3_run(run, trust_pickles)
        act = spatial_act(cfg, sb3_files.load_model(run, cfg, info))
        return SpatialPolicy(cfg, lambda _: act,  # type: ignore[arg-type]
                             int(info.get("episodes_done", 0)))
    cfg, learner = spatial_table.load_run(run)
    if learner is None:
        raise CheckpointError(f"{run}: a {cfg.learning.algorithm} run without its SB3 "
                              "checkpoint; nothing to evaluate yet")
    act = learner.greedy_act()
    return SpatialPolicy(cfg, lambda _: act, learner.episodes_done)


# -- forcerl evaluate --------------------------------------------------------------------------
@dataclass(frozen=True, slots=True, kw_only=True)
class SpatialEvalRequest:
    """The options of ``forcerl evaluate`` a spatial experiment takes (None = the
    config's)."""

    run_dir: Path | None = None
    experiment: Path | str | None = None
    policy: str | None = None
    """greedy (a run's, the default with a run), random or constant:K (direction K,
    ``constant:down`` the default without a run)"""
    n_starts: int | None = None
    duration: float | None = None
    baselines: bool = False
    name: str | None = None
    out_dir: Path | None = None
    allow_mixed_budgets: bool = False
    trust_pickles: bool = False
    refused: tuple[str, ...] = ()
    """options of the planar test that were given (the CLI's flags): refused"""


def _budget(req: SpatialEvalRequest, cfg: SpatialConfig) -> SpatialConfig:
    """``cfg`` with the request's starts and horizon (checked as the config checks them)."""
    budget = Budget(n_starts=req.n_starts, duration=req.duration)
    try:
        return budget.apply(cfg)  # type: ignore[arg-type,return-value]
    except ConfigError as exc:  # a rule that ties the horizon to the step
        raise EvaluationError("; ".join(p.removeprefix("evaluation.") for p in exc.problems),
                              field="duration") from None


def _eval_name(req: SpatialEvalRequest, cfg: SpatialConfig, policy: str, base: SpatialConfig
               ) -> str:
    """The folder under eval/: the policy's, apart when the starts or horizon are not the
    experiment's own (``protocol.eval_name``'s rule)."""
    if req.name is not None:
        return req.name
    name = policy.replace(":", "")
    if cfg.evaluation.starts != base.evaluation.starts:
        name += f"-starts{cfg.evaluation.starts}"
    if cfg.evaluation.duration != base.evaluation.duration:
        name += f"-{cfg.evaluation.duration:g}s"
    return name


def _one(cfg: SpatialConfig, text: str, act_for: ActFor | None) -> SpatialResult:
    """Policy ``text`` (greedy: ``act_for``'s) on ``cfg``'s protocol."""
    if text == "greedy":
        assert act_for is not None
        return evaluate_spatial_policy(cfg, act_for(cfg), name="greedy")
    name, act = builtin_policy(cfg, text)
    return evaluate_spatial_policy(cfg, act, name=name)


def _policies(req: SpatialEvalRequest, default: str, have_run: bool) -> list[str]:
    main = (req.policy or default).strip()
    if main == "greedy" and not have_run:
        raise EvaluationError("policy greedy: the learned policy of a run; without a run give "
                              "random or constant:K", field="policy")
    extra = [b for b in BASELINES if b != main] if req.baselines else []
    return [main, *extra]


def run_spatial_evaluation(req: SpatialEvalRequest) -> SpatialEvalReport:
    """Evaluate what ``req`` names (module docstring) and write the results."""
    from forcerl_cli.evaluation.protocol import write_evaluation

    if req.refused:
        raise EvaluationError(
            f"{', '.join(req.refused)}: not for a spatial experiment (its test takes --policy, "
            "--starts, --duration, --baselines, --name, --out); forcerl watch RUN shows a "
            "spatial policy acting")
    if req.name is not None and name_problem(req.name):
        raise EvaluationError(f"name {req.name!r}: {name_problem(req.name)}", field="name")
    if (req.run_dir is None) == (req.experiment is None):
        raise EvaluationError("give run_dir (a run or a seed group) or experiment (a file), "
                              "not both or neither")
    if req.experiment is not None:
        base = load_experiment(req.experiment)
        assert is_spatial(base)
        cfg = _budget(req, base)
        texts = _policies(req, "constant:down", have_run=False)
        results = [_one(cfg, t, None) for t in texts]
        ctx = EvalContext(experiment=cfg.name, fingerprint=cfg.fingerprint())
        folder = None
        if req.out_dir is not None:
            folder = write_evaluation(Path(req.out_dir) / "eval" / _eval_name(
                req, cfg, results[0].policy.name, base), results, ctx.to_json())  # type: ignore[arg-type]
        return _report(results, folder, cfg, ctx)
    run_dir = Path(req.run_dir)  # type: ignore[arg-type]
    if is_group(run_dir):
        return _evaluate_group(req, run_dir)
    policy = load_spatial_policy(run_dir, req.trust_pickles)
    cfg = _budget(req, policy.cfg)
    texts = _policies(req, "greedy", have_run=True)
    results = [_one(cfg, t, policy.act_for) for t in texts]
    ctx = EvalContext(run_dir=str(run_dir), experiment=cfg.name, seed=cfg.seed,
                      episodes_done=policy.episodes_done, fingerprint=cfg.fingerprint())
    folder = write_evaluation(run_dir / "eval" / _eval_name(req, cfg, results[0].policy.name,
                                                            policy.cfg),
                              results, ctx.to_json())  # type: ignore[arg-type]
    return _report(results, folder, cfg, ctx)


@dataclass(frozen=True, slots=True, kw_only=True)
class SpatialEvalReport(EvalReport):
    """``EvalReport`` with a seed group's worst seed beside its mean."""

    worst: dict[str, Any] | None = None

    @property
    def summary(self) -> dict[str, Any]:
        out = EvalReport.summary.fget(self)  # type: ignore[attr-defined]
        return out if self.worst is None else out | {"worst": self.worst}

    def table(self) -> str:
        text = EvalReport.table(self)
        if self.worst is not None:
            text += (f"\nworst seed: {self.worst['seed']}, "
                     f"{self.worst['success_rate']:.1%}")
        return text


def _report(results: list[SpatialResult], folder: Path | None, cfg: SpatialConfig,
            ctx: EvalContext, group: GroupSummary | None = None,
            labels: list[str] | None = None) -> SpatialEvalReport:
    worst = None
    if group is not None:
        w = min(group.seeds, key=lambda r: (r.result.success_rate, r.seed))
        worst = {"seed": w.seed, "success_rate": w.result.success_rate}
    return SpatialEvalReport(results=results,  # type: ignore[arg-type]
                             labels=labels or [r.policy.name for r in results], folder=folder,
                             config=cfg, context=ctx, group=group,  # type: ignore[arg-type]
                             worst=worst)


def _evaluate_group(req: SpatialEvalRequest, group: Path) -> SpatialEvalReport:
    """Every seed of a spatial seed group, each written to its own eval/, then the mean
    (95 % t-interval) and the worst seed into the group's eval/."""
    from forcerl_cli.evaluation.protocol import write_evaluation
    from forcerl_cli.io import storage

    _, runs = group_runs(group)
    if not runs:
        raise CheckpointError(f"{group}: the seed group holds no runs")
    mixed = mixed_budgets(group, runs, req.allow_mixed_budgets)
    texts = _policies(req, "greedy", have_run=True)
    rows: list[SeedRow] = []
    cfg0: SpatialConfig | None = None
    name = ""
    for run in runs:
        policy = load_spatial_policy(run, req.trust_pickles)
        cfg = _budget(req, policy.cfg)
        cfg0 = same_physics(run, cfg, cfg0)
        r = _one(cfg, texts[0], policy.act_for)
        name = _eval_name(req, cfg, r.policy.name, policy.cfg)
        write_evaluation(run / "eval" / name, [r],  # type: ignore[list-item]
                         {"run_dir": str(run), "seed": cfg.seed,
                          "episodes_done": policy.episodes_done})
        rows.append(SeedRow(seed=cfg.seed, episodes_done=policy.episodes_done,
                            result=r))  # type: ignore[arg-type]
    assert cfg0 is not None
    mean, lo, hi = mean_t_interval([r.result.success_rate for r in rows])
    baselines = [_one(cfg0, t, None) for t in texts[1:]]
    summary = GroupSummary(group=Path(group), experiment=cfg0.name, policy=texts[0],
                           seeds=tuple(rows), mean_success_rate=mean,
                           mean_success_ci95=(max(0.0, lo), min(1.0, hi)),
                           n_starts=cfg0.evaluation.starts,
                           baselines=tuple(baselines),  # type: ignore[arg-type]
                           mixed_budgets=mixed)
    folder = Path(group) / "eval" / name
    results = [r.result for r in rows] + baselines
    labels = [f"seed {r.seed} {texts[0]}" for r in rows] + [b.policy.name for b in baselines]
    report = _report(results, folder, cfg0, EvalContext(experiment=cfg0.name,
                                                        fingerprint=cfg0.fingerprint()),
                     summary, labels)
    folder.mkdir(parents=True, exist_ok=True)
    storage.write_text_atomic(folder / "summary.json",
                              json.dumps(report.summary, indent=2) + "\n")
    return report


# -- forcerl robustness ------------------------------------------------------------------------
def load_spatial_target(target: Path, budget: Budget | None = None,
                        trust_pickles: bool = False) -> Target:
    """Every run of a spatial ``target`` (a run, or each seed of a group in seed order),
    its budget applied."""
    budget = budget or Budget()
    if budget.engine is not None:
        raise EvaluationError(f"engine {budget.engine!r}: a spatial run has one engine, "
                              "MuJoCo", field="engine")
    runs = group_runs(target)[1] if is_group(target) else [Path(target)]
    loaded = []
    for run in runs:
        p = load_spatial_policy(run, trust_pickles)
        cfg = budget.apply(p.cfg)  # type: ignore[arg-type]
        loaded.append((cfg.seed, cfg, p.act_for))
    return Target(Path(target), loaded)  # type: ignore[arg-type]


def run_spatial_robustness(targets: list[Path], suite_path: Path | None = None,
                           out_dir: Path | None = None, budget: Budget | None = None,
                           trust_pickles: bool = False) -> tuple[dict[str, Any], str, Path]:
    """Every spatial target under the suite (default: ``suites/spatial.yaml``); written as
    ``robustness_runs.run_robustness`` writes a planar one."""
    budget = budget or Budget()
    check_targets(targets)
    planar = [str(t) for t in targets if not is_spatial_target(Path(t))]
    if planar:
        raise EvaluationError(f"{', '.join(planar)}: not a spatial run; a spatial suite runs "
                              "on spatial runs only (test planar runs apart)")
    suite = load_spatial_suite(suite_path)
    loaded = [load_spatial_target(Path(t), budget, trust_pickles) for t in targets]
    return robustness_of(loaded, suite, out_dir, budget, runner=evaluate_spatial_suite)
