"""``forcerl evaluate`` as a library call: a run, a seed group, or an experiment alone.

``EvalRequest`` (``eval_request``) holds the command's options, typed;
``run_evaluation`` resolves the target, evaluates the main policy (and the baselines on
the same starts), writes ``eval/<name>/summary.json`` and the per-start CSVs, and returns
an ``EvalReport``: the ``results`` (``EvaluationResult`` dataclasses, traces included)
other writers consume, what was evaluated (``EvalContext``) and, for a seed group, the
``GroupSummary``.  The JSON summary is built from them (``EvalReport.summary``), never
read back from disk.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import statistics
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from forcerl_cli.config import ExperimentConfig, load_experiment, name_problem
from forcerl_cli.errors import CheckpointError, EvaluationError
from forcerl_cli.evaluation.any_policy import evaluate_policy, load_policy
from forcerl_cli.evaluation.protocol import (
    BASELINES,
    EvaluationResult,
    Policy,
    eval_name,
    evaluate,
    evaluation_summary,
    format_table,
    parse_policy,
    write_evaluation,
)
from forcerl_cli.evaluation.stats import mean_t_interval
from forcerl_cli.experiments.eval_request import (
    EvalRequest,
    PolicySpec,
    finite_option,
    on_engine,
)
from forcerl_cli.experiments.eval_request import checked_start as checked_start  # re-export
from forcerl_cli.learners.select import is_tabular
from forcerl_cli.runs.groups import group_runs, is_group

if TYPE_CHECKING:
    from forcerl_cli.io.trace_sinks import EvalTraceWriter


@dataclass(frozen=True, slots=True, kw_only=True)
class EvalContext:
    """What was evaluated (the head of ``summary.json``); None = not applicable."""

    experiment: str
    fingerprint: str | None = None
    run_dir: str | None = None
    seed: int | None = None
    episodes_done: int | None = None
    engine: str | None = None
    """the engine tested on, when not native (``runs.folder.engine_name``)"""

    def to_json(self) -> dict[str, Any]:
        return {k: v for k, v in dataclasses.asdict(self).items() if v is not None}


@dataclass(frozen=True, slots=True, kw_only=True)
class SeedRow:
    """One seed of a seed-group evaluation."""

    seed: int
    episodes_done: int
    result: EvaluationResult

    def to_json(self) -> dict[str, Any]:
        r = self.result
        lo, hi = r.success_ci95
        times = [s.success_s for s in r.starts if s.success_s is not None]
        median = statistics.median(times) if times else None
        return {"seed": self.seed, "episodes_done": self.episodes_done,
                "success_rate": r.success_rate, "success_ci95": [lo, hi],
                "successes": r.successes, "n_starts": r.n_starts,
                "median_time_to_success_s": median}


@dataclass(frozen=True, slots=True, kw_only=True)
class GroupSummary:
    """A seed group's evaluation: every seed and the mean success with a t-interval."""

    group: Path
    experiment: str
    policy: str
    seeds: tuple[SeedRow, ...]
    mean_success_rate: float
    mean_success_ci95: tuple[float, float]
    """95 % t-interval of the mean over seeds, clipped to [0, 1]"""
    n_starts: int
    baselines: tuple[EvaluationResult, ...] = ()
    mixed_budgets: bool = False
    """the seeds trained different numbers of episodes (--allow-mixed-budgets)"""

    def to_json(self) -> dict[str, Any]:
        return {"group": str(self.group), "experiment": self.experiment, "policy": self.policy,
                "seeds": [r.to_json() for r in self.seeds],
                "mean_success_rate": self.mean_success_rate,
                "mean_success_ci95": list(self.mean_success_ci95),
                "success_rate": self.mean_success_rate, "n_starts": self.n_starts,
                "n_seeds": len(self.seeds), "baselines": [b.summary() for b in self.baselines],
                "mixed_budgets": self.mixed_budgets}


@dataclass(frozen=True, slots=True, kw_only=True)
class EvalReport:
    """What ``run_evaluation`` did: the results, where they went, what was evaluated."""

    results: list[EvaluationResult]
    """main policy first, then baselines (for a group: one main result per seed)"""
    labels: list[str]
    folder: Path | None
    config: ExperimentConfig
    context: EvalContext
    group: GroupSummary | None = None
    trace_path: Path | None = None
    """the ``eval.mcap`` written while evaluating (``EvalRequest.trace_file``), else None"""

    @property
    def summary(self) -> dict[str, Any]:
        """The JSON summary (``--json``, ``summary.json``)."""
        if self.group is not None:
            return self.group.to_json()
        return evaluation_summary(self.results, self.context.to_json())

    def table(self) -> str:
        text = format_table(self.results, self.labels)
        for r in self.results:
            h = r.summary()
            if h.get("handovers"):
                st, ov, e = (h["median_settling_s"], h["median_overshoot_n"],
                             h["median_steady_state_error_n"])
                text += (f"\nhand-over {r.policy.name} to {r.hold_force_n:g} N: "
                         f"{h['settled']}/{h['handovers']} settled within "
                         f"{100 * self.config.evaluation.settle_band:g} %, median settling "
                         f"{'-' if st is None else f'{st:.3f} s'}, overshoot {ov:.2f} N, "
                         f"steady-state error {e:+.2g} N")
        learner = functools.partial(_learner, self.config)
        if self.context.episodes_done is not None:
            text += (f"\n{learner()} episode {self.context.episodes_done} (the run's last "
                     "checkpoint)")
        g = self.group
        if g is not None:
            lo, hi = g.mean_success_ci95
            text += (f"\nmean over {len(g.seeds)} seeds: {g.mean_success_rate:.1%} "
                     f"(95% t-interval {_pct(lo)} to {_pct(hi)})")
            done = [r.episodes_done for r in g.seeds]
            text += (f"\n{learner(True)} episode {done[0]} (every seed)" if not g.mixed_budgets
                     else f"\nmixed budgets (--allow-mixed-budgets): the seeds trained "
                     f"{min(done)} to {max(done)} episodes")
        return text


def _learner(cfg: ExperimentConfig, plural: bool = False) -> str:
    """What a run of ``cfg`` has learnt, before an episode number: ``Q-table of``, or its
    SB3 model, ``DQN model after``."""
    s = "s" if plural else ""
    return (f"Q-table{s} of" if is_tabular(cfg)
            else f"{cfg.learning.algorithm.upper()} model{s} after")


def _pct(v: float) -> str:
    return "-" if v != v else f"{v:.1%}"


def _options(req: EvalRequest, cfg: ExperimentConfig, default_policy: str,
             streamed: bool = False
             ) -> tuple[Policy, np.ndarray | None, tuple[float, float] | None]:
    """The policy, the given starts and the single start; refuses an evaluation too big for
    memory (``streamed``: the traced starts go to the trace file one at a time)."""
    from forcerl_cli.io import resources

    spec = req.policy or PolicySpec.parse(default_policy)
    policy = spec.policy(cfg.control.n_actions)  # Python code: evaluated by _run_one
    start = req.start
    starts = np.array([start]) if start else None
    if req.n_starts is not None and req.n_starts < 1:
        raise EvaluationError(f"n_starts = {req.n_starts}: must be >= 1", field="n_starts")
    finite_option("duration", req.duration, "s")
    finite_option("hold_force", req.hold_force, "N")
    n, duration, traced = _sizes(req, cfg)
    beyond = [i for i in req.trace if i >= n] if isinstance(req.trace, tuple) else []
    if beyond:
        raise EvaluationError(
            f"trace {','.join(map(str, req.trace))}: this evaluation has {n} start"
            f"{'s' if n > 1 else ''} (indices 0 to {n - 1}); nothing to trace at "
            f"{', '.join(map(str, beyond))}", field="trace")
    resources.check(resources.evaluation_estimate(cfg, n, max(duration, 0.0), traced,
                                                  streamed=streamed), "this evaluation")
    return policy, starts, start


def _sizes(req: EvalRequest, cfg: ExperimentConfig) -> tuple[int, float, int]:
    """(starts, duration [s], traced starts) of the evaluation ``req`` asks of ``cfg``."""
    n = 1 if req.start else (cfg.evaluation.starts if req.n_starts is None else req.n_starts)
    duration = cfg.evaluation.duration if req.duration is None else req.duration
    traced = n if (req.start or req.trace == "all") else len(req.trace)
    return n, duration, traced


def _run_one(req: EvalRequest, cfg: ExperimentConfig, policy: Policy, guide: np.ndarray | None,
             starts: np.ndarray | None, stream: EvalTraceWriter | None = None
             ) -> EvaluationResult:
    """One policy over the starts; with ``stream`` every start goes to the trace as soon as
    it is simulated (the result then keeps no trace)."""
    spec = req.policy
    if spec is not None and spec.python and policy.kind == spec.name:
        r = evaluate_policy(cfg, load_policy(spec.text), observation=req.observation,
                            starts=starts, n_starts=req.n_starts, duration=req.duration,
                            lookup=req.lookup, hold_force=req.hold_force, name=spec.name)
        if stream is not None:
            stream.add_result(r.policy.name, r)
        return r
    trace = "all" if starts is not None else req.trace
    on_start = None if stream is None else functools.partial(stream.add, policy.name)
    return evaluate(cfg, policy, guide=guide, starts=starts, n_starts=req.n_starts,
                    duration=req.duration, lookup=req.lookup, hold_force=req.hold_force,
                    trace=trace, on_start=on_start)


def _open_stream(req: EvalRequest, cfg: ExperimentConfig, folder: Path | None
                 ) -> EvalTraceWriter | None:
    """The trace written while evaluating into ``folder`` (None: the current folder, and
    only when a start is traced), or None without ``req.trace_file``."""
    from forcerl_cli.io import resources, trace_sinks
    from forcerl_cli.io.storage import os_error
    from forcerl_cli.io.trace_schemas import EVAL_FILE

    if not req.trace_file or (folder is None and not (req.trace or req.start)):
        return None
    folder = Path(".") if folder is None else folder
    _, duration, traced = _sizes(req, cfg)
    resources.check_trace_disk(folder, traced * round(duration / cfg.simulation.dt))
    try:
        folder.mkdir(parents=True, exist_ok=True)
        return trace_sinks.EvalTraceWriter(folder / EVAL_FILE, cfg, req.command)
    except OSError as exc:
        raise os_error(folder, exc, "cannot write the evaluation trace") from None


def _missing_dirs(folder: Path | None) -> list[Path]:
    """``folder`` and those of its parents that do not exist yet, deepest first: what an
    evaluation that fails may remove again (``_remove_empty``)."""
    out: list[Path] = []
    p = None if folder is None else Path(folder)
    while p is not None and not p.exists() and not p.is_symlink() and p != p.parent:
        out.append(p)
        p = p.parent
    return out


def _remove_empty(dirs: list[Path]) -> None:
    """Remove the folders a failed evaluation created, deepest first, while empty."""
    for d in dirs:
        try:
            d.rmdir()
        except OSError:
            return


def _name(req: EvalRequest, cfg: ExperimentConfig, policy: Policy,
          start: tuple[float, float] | None) -> str:
    """The folder name under eval/ (``eval_name``), known before evaluating."""
    lookup = cfg.evaluation.lookup if req.lookup is None else req.lookup
    return req.name or eval_name(policy, start=start, lookup=lookup, hold_force=req.hold_force,
                                 **_apart(req, cfg, start)) + _engine_suffix(cfg)


def _engine_suffix(cfg: ExperimentConfig) -> str:
    """What an evaluation folder's name adds for a test on another engine than native."""
    return "" if cfg.simulation.engine == "native" else f"-{cfg.simulation.engine}"


def _apart(req: EvalRequest, cfg: ExperimentConfig,
           start: tuple[float, float] | None = None) -> dict[str, Any]:
    """The starts and duration that name an evaluation apart from the experiment's own."""
    n = None if start or req.n_starts in (None, cfg.evaluation.starts) else req.n_starts
    d = None if req.duration in (None, cfg.evaluation.duration) else req.duration
    return {"n_starts": n, "duration": d}


def _engine(cfg: ExperimentConfig) -> str | None:
    """The engine a test ran on, for its summary (None for native, as before engines)."""
    from forcerl_cli.runs.folder import engine_name

    return None if cfg.simulation.engine == "native" else engine_name(cfg)


def _baselines(req: EvalRequest, cfg: ExperimentConfig, starts: np.ndarray | None,
               main: Policy, stream: EvalTraceWriter | None = None) -> list[EvaluationResult]:
    if not req.baselines:
        return []
    out = []
    for text in BASELINES:
        b = parse_policy(text, cfg.control.n_actions)
        if b.name != main.name:
            out.append(_run_one(req, cfg, b, None, starts, stream))
    return out


def run_evaluation(req: EvalRequest) -> EvalReport:
    """Evaluate what ``req`` names and write the results (see the module docstring)."""

    if req.name is not None and name_problem(req.name):
        raise EvaluationError(f"name {req.name!r}: {name_problem(req.name)}", field="name")
    if req.out_dir is not None and any(ord(c) < 32 or ord(c) == 127 for c in str(req.out_dir)):
        raise EvaluationError(f"out_dir {str(req.out_dir)!r}: control characters are not "
                              "allowed in a path", field="out_dir")
    if (req.run_dir is None) == (req.experiment is None):
        raise EvaluationError("give run_dir (a run or a seed group) or experiment (a file), "
                              "not both or neither")
    if req.experiment is not None:
        return _evaluate_experiment(req, Path(req.experiment))
    if req.policy is not None and req.policy.python:
        raise EvaluationError(f"policy {req.policy.text}: a Python policy is evaluated on "
                              "experiment FILE, without a run folder", field="policy",
                              also=("experiment",))
    run_dir = Path(req.run_dir)  # type: ignore[arg-type]
    _check_run_folder(run_dir)
    if is_group(run_dir):
        return _evaluate_group(req, run_dir)
    return _evaluate_one_run(req, run_dir)


def _evaluate_one_run(req: EvalRequest, run_dir: Path) -> EvalReport:
    """One run folder's policy (and the baselines), written to its eval/ folder."""
    opened: list[EvalTraceWriter] = []
    made: list[Path] = []

    def open_stream(cfg: ExperimentConfig, policy: Policy, start: tuple[float, float] | None
                    ) -> EvalTraceWriter | None:
        folder = run_dir / "eval" / _name(req, cfg, policy, start)
        made.extend(_missing_dirs(folder))
        stream = _open_stream(req, cfg, folder)
        opened.extend([stream] if stream is not None else [])
        return stream

    try:
        cfg, policy, start, results, done = _evaluate_run(
            req, run_dir, open_stream if req.trace_file else None)
        stream = opened[0] if opened else None
        starts = np.array([start]) if start else None
        results += _baselines(req, cfg, starts, policy, stream)
        name = _name(req, cfg, policy, start)
        ctx = EvalContext(run_dir=str(run_dir), experiment=cfg.name, seed=cfg.seed,
                          episodes_done=done, fingerprint=cfg.fingerprint(),
                          engine=_engine(cfg))
        folder = write_evaluation(run_dir / "eval" / name, results, ctx.to_json(),
                                  trace=stream)
    except BaseException:
        for w in opened:
            w.abort()
        _remove_empty(made)
        raise
    return EvalReport(results=results, labels=[r.policy.name for r in results], folder=folder,
                      config=cfg, context=ctx, trace_path=None if stream is None else stream.path)


def _evaluate_experiment(req: EvalRequest, experiment: Path) -> EvalReport:
    """A policy on an experiment alone, written to ``out_dir``/eval/ if given."""
    cfg = on_engine(load_experiment(experiment), req.engine)
    policy, starts, start = _options(req, cfg, "constant:0", streamed=req.trace_file)
    name = _name(req, cfg, policy, start)
    ctx = EvalContext(experiment=cfg.name, fingerprint=cfg.fingerprint(), engine=_engine(cfg))
    folder = None if req.out_dir is None else Path(req.out_dir) / "eval" / name
    made = _missing_dirs(folder)
    stream = _open_stream(req, cfg, folder)
    try:
        results = [_run_one(req, cfg, policy, None, starts, stream)]
        results += _baselines(req, cfg, starts, policy, stream)
        if folder is not None:
            write_evaluation(folder, results, ctx.to_json(), trace=stream)
        elif stream is not None and not stream.traced:
            stream.abort()  # no traced start and no folder: no trace, as before
            stream = None
        elif stream is not None:
            stream.close()
    except BaseException:
        if stream is not None:
            stream.abort()
        _remove_empty(made)
        raise
    return EvalReport(results=results, labels=[r.policy.name for r in results],
                      folder=folder, config=cfg, context=ctx,
                      trace_path=None if stream is None else stream.path)


def _check_run_folder(path: Path) -> None:
    """Refuse an experiment file or a preset name given for a run folder, naming what it is
    and the option that evaluates it (``--experiment``)."""
    from forcerl_cli.config import preset_names

    if path.is_dir():
        return
    hint = (f"evaluate a baseline policy on it with --experiment {path}, or train it first "
            f"(forcerl train {path})")
    if path.is_file() and path.suffix.lower() in (".yaml", ".yml"):
        raise CheckpointError(f"{path}: an experiment file, not a run folder; {hint}")
    if path.is_file():
        from forcerl_cli.io.storage import CONFIG_FILE

        folder = (f"the run folder that holds it, {path.parent}"
                  if (path.parent / CONFIG_FILE).is_file()
                  else "the run folder that forcerl train printed (or a seed group)")
        raise CheckpointError(f"{path}: a file, not a run folder; give {folder}")
    if str(path) in preset_names():
        raise CheckpointError(f"{path}: no such run folder; {path} is a built-in preset: "
                              f"{hint}")


def same_physics(run: Path, cfg: Any, first: Any) -> Any:
    """``first``, the config of a group's first run (``cfg`` when it is None), refusing a
    run whose fingerprint differs from it: the seeds of a group share one physics."""
    if first is not None and cfg.fingerprint() != first.fingerprint():
        raise CheckpointError(f"{run}: config fingerprint {cfg.fingerprint()} differs from "
                              f"the group's first run ({first.fingerprint()}); the seeds do "
                              "not share one physics")
    return cfg if first is None else first


def mixed_budgets(group: Path, runs: list[Path], allowed: bool) -> bool:
    """The seeds of ``group`` trained different numbers of episodes (from run.json, tables
    and SB3 runs alike): refused unless ``allowed`` (``allow_mixed_budgets``)."""
    from forcerl_cli.io import storage

    budgets = {}
    for run in runs:
        info = storage.read_run_json(run)
        # an SB3 run with n_envs copies may end a few episodes past its budget
        budgets[int(info.get("seed", len(budgets)))] = int(
            info.get("episodes_budget", info.get("episodes_done", 0)))
    mixed = len(set(budgets.values())) > 1
    if mixed and not allowed:
        shown = ", ".join(f"seed {s}: {n}" for s, n in budgets.items())
        raise EvaluationError(f"{group}: the seeds trained different numbers of episodes "
                              f"({shown}); resume the short ones, or pass "
                              "allow_mixed_budgets to average them anyway",
                              also=("allow_mixed_budgets",))
    return mixed


def _evaluate_group(req: EvalRequest, group: Path) -> EvalReport:
    from forcerl_cli.io import storage

    _, runs = group_runs(group)
    if req.start:
        raise EvaluationError("start evaluates one start; over a seed group use n_starts "
                              "(or evaluate one seed's folder)", field="start",
                              also=("n_starts",))
    per_seed: dict[int, EvaluationResult] = {}
    cfg0 = None
    rows: list[SeedRow] = []
    mixed = mixed_budgets(group, runs, req.allow_mixed_budgets)
    for run in runs:
        cfg, policy, _, (r,), done = _evaluate_run(req, run)
        cfg0 = same_physics(run, cfg, cfg0)
        name = req.name or eval_name(policy, lookup=r.lookup, hold_force=req.hold_force,
                                     **_apart(req, cfg)) + _engine_suffix(cfg)
        head = {"run_dir": str(run), "seed": cfg.seed, "episodes_done": done}
        if _engine(cfg) is not None:
            head["engine"] = _engine(cfg)
        write_evaluation(run / "eval" / name, [r], head)
        per_seed[cfg.seed] = r
        rows.append(SeedRow(seed=cfg.seed, episodes_done=done, result=r))
    if cfg0 is None:
        raise CheckpointError(f"{group}: the seed group holds no runs")
    rates = [r.success_rate for r in per_seed.values()]
    mean, lo, hi = mean_t_interval(rates)
    lo, hi = max(0.0, lo), min(1.0, hi)  # a rate lies in [0, 1]; the t-interval may not
    baselines = _baselines(req, cfg0, None, next(iter(per_seed.values())).policy)
    summary = GroupSummary(group=Path(group), experiment=cfg0.name, policy=policy.name,
                           seeds=tuple(rows), mean_success_rate=mean, mean_success_ci95=(lo, hi),
                           n_starts=next(iter(per_seed.values())).n_starts,
                           baselines=tuple(baselines), mixed_budgets=mixed)
    folder = Path(group) / "eval" / name
    folder.mkdir(parents=True, exist_ok=True)
    storage.write_text_atomic(folder / "summary.json",
                              json.dumps(summary.to_json(), indent=2) + "\n")
    results = list(per_seed.values()) + baselines
    labels = [f"seed {s} {r.policy.name}" for s, r in per_seed.items()]
    labels += [b.policy.name for b in baselines]
    return EvalReport(results=results, labels=labels, folder=folder, config=cfg0,
                      context=EvalContext(experiment=cfg0.name, fingerprint=cfg0.fingerprint(),
                                          engine=_engine(cfg0)),
                      group=summary)


def _evaluate_run(req: EvalRequest, run_dir: Path, open_stream: Any = None
                  ) -> tuple[ExperimentConfig, Policy, tuple[float, float] | None,
                             list[EvaluationResult], int]:
    """The main policy of one run (a table's guide or an SB3 model): the config, the policy,
    the single start (or None), [its result] and the episodes the run has trained.
    ``open_stream(cfg, policy, start)`` gives the trace to stream the starts to (or None)."""
    from forcerl_cli.learners import qtable, sb3_files

    if not sb3_files.is_sb3_run(run_dir):
        cfg, agent, _ = qtable.load_run(run_dir)
        cfg = on_engine(cfg, req.engine)
        policy, starts, start = _options(req, cfg, "greedy",
                                         streamed=open_stream is not None)
        stream = open_stream(cfg, policy, start) if open_stream else None
        guide = agent.guide if policy.kind == "greedy" else None
        return cfg, policy, start, [_run_one(req, cfg, policy, guide, starts, stream)], \
            agent.episodes_done
    cfg, info = sb3_files.load_sb3_run(run_dir, req.trust_pickles)
    cfg = on_engine(cfg, req.engine)
    policy, starts, start = _options(req, cfg, "greedy", streamed=open_stream is not None)
    stream = open_stream(cfg, policy, start) if open_stream else None
    done = int(info.get("episodes_done", 0))
    if policy.kind != "greedy":
        return cfg, policy, start, [_run_one(req, cfg, policy, None, starts, stream)], done
    model = sb3_files.load_model(run_dir, cfg, info)
    result = evaluate_policy(cfg, model, observation=cfg.learning.observation,
                             starts=starts, n_starts=req.n_starts, duration=req.duration,
                             lookup=req.lookup, hold_force=req.hold_force, name="greedy")
    if stream is not None:
        stream.add_result(result.policy.name, result)
    return cfg, policy, start, [result], done
