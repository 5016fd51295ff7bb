"""Hyperparameter sweeps on Optuna: trials of seed groups, pruned on greedy success.

A trial samples every key of the space (``space``), trains the experiment with those values
over the sweep's seeds in rungs (``cells.train_in_rungs``: bit-exact with one long run),
reports the mean greedy success after each rung to Optuna (the pruner compares trials at
the same number of episodes) and ends with the objective:

==============  ==========================================================================
``success``     mean greedy success over the seeds after the last episode (default); ties
                go to fewer episodes to 95 %: + 1e-4 (1 - E95 / 10,000)
``lower95``     the lower end of the 95 % t-interval of the seeds' success (rewards seeds
                that agree), the same tie-break
``episodes95``  fewest episodes whose mean greedy success reaches 95 %: 2 - E95 / 10,000
                when reached, else the final mean success (< 0.95): reaching beats not
==============  ==========================================================================

A sweep is an Optuna study in a storage (``optuna_storage``); any number of
``forcerl sweep`` processes with the same storage and study name share its trials:
``--trials N`` is the study's total, trial numbers come from the database, and a worker
whose trial would be the (N+1)-th marks it failed with ``surplus`` set instead of running
it.  The study keeps the space, the base experiment, the seeds and the objective in its
user attributes; another space under the same name is refused.  Every trial's seed group
is ``<sweep folder>/trials/<number>/`` (user attribute ``folder``, with the host).
"""

from __future__ import annotations

import json
import logging
import math
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from forcerl_cli.config import ExperimentConfig, apply_overrides
from forcerl_cli.errors import ConfigError, ForcerlError
from forcerl_cli.experiments.optuna_storage import SWEEP_MARK, other_kind
from forcerl_cli.experiments.space import Space

OBJECTIVES = ("success", "lower95", "episodes95")
PRUNERS = ("median", "halving", "none")
ATTR = SWEEP_MARK
TIE = 1e-4


class SurplusTrialError(Exception):
    """This trial would exceed the study's requested number of trials."""


class InvalidTrialError(Exception):
    """The sampled values break a cross-field rule of the experiment."""


@dataclass(frozen=True, slots=True)
class SweepSpec:
    """Everything a worker needs (picklable: workers are spawned processes)."""

    base: dict[str, Any]
    """the resolved base experiment (``ExperimentConfig.to_mapping``)"""
    space: Space
    seeds: tuple[int, ...]
    objective: str = "success"
    pruner: str = "median"
    rung: int = 50
    """episodes per rung: the pruner sees the greedy success every ``rung`` episodes"""
    rung_starts: int = 100
    """evaluation starts of the intermediate rungs (the last rung: evaluation.starts)"""
    trials: int = 20
    folder: str = "runs/sweeps/sweep"
    heartbeat: float = 10.0
    command: str = ""
    """the command line, for each run's ``command.txt``"""

    def identity(self) -> dict[str, Any]:
        """What must agree for two processes to work on one study."""
        return {"space": self.space.spec(), "base": self.base, "seeds": list(self.seeds),
                "objective": self.objective, "rung": self.rung,
                "rung_starts": self.rung_starts}

    def config(self, values: dict[str, Any]) -> ExperimentConfig:
        raw = apply_overrides(self.base, self.space.overrides(values))
        return ExperimentConfig.from_mapping(raw, source="trial")


def score(objective: str, mean: float, per_seed: list[float], e95: int | None) -> float:
    """The objective value of a finished trial (see the module docstring)."""
    from forcerl_cli.evaluation.stats import mean_t_interval

    tie = TIE * (1 - e95 / 10_000) if e95 is not None else 0.0
    if objective == "success":
        return mean + tie
    if objective == "lower95":
        lo = mean_t_interval(per_seed)[1] if len(per_seed) > 1 else mean
        return max(0.0, lo) + tie
    if objective == "episodes95":
        return 2 - e95 / 10_000 if e95 is not None else mean
    raise ConfigError(f"--objective {objective!r}: must be one of {', '.join(OBJECTIVES)}")


def make_pruner(name: str, rung: int) -> Any:
    import optuna

    if name == "median":
        return optuna.pruners.MedianPruner(n_startup_trials=8, n_warmup_steps=0)
    if name == "halving":
        return optuna.pruners.SuccessiveHalvingPruner(min_resource=rung, reduction_factor=3)
    if name == "none":
        return optuna.pruners.NopPruner()
    raise ConfigError(f"--pruner {name!r}: must be one of {', '.join(PRUNERS)}")


def _quiet_optuna() -> None:
    import optuna

    optuna.logging.set_verbosity(optuna.logging.ERROR)
    logging.getLogger("optuna").setLevel(logging.ERROR)


def open_study(spec: SweepSpec, url: str, name: str, create: bool = True) -> Any:
    """Create or load study ``name``; refuse one made with another space or base."""
    import optuna

    from forcerl_cli.experiments.optuna_storage import DatabaseError, open_storage, redact

    _quiet_optuna()
    storage = open_storage(url, spec.heartbeat)
    sampler = optuna.samplers.TPESampler(n_startup_trials=10, multivariate=True,
                                         constant_liar=True, seed=None)
    try:
        study = optuna.create_study(study_name=name, storage=storage, direction="maximize",
                                    sampler=sampler, pruner=make_pruner(spec.pruner, spec.rung),
                                    load_if_exists=create)
    except KeyError:
        raise DatabaseError(f"study {name!r} does not exist in {redact(url)}") from None
    except Exception as exc:
        if isinstance(exc, ForcerlError):
            raise
        raise DatabaseError(f"storage {redact(url)}: {str(exc).splitlines()[0]}",
                            field="storage") from None
    mine = spec.identity()
    theirs = study.user_attrs.get(ATTR)
    if theirs is None and (study.user_attrs or study.get_trials(deepcopy=False)):
        # another tool's, or a forcerl study's cells
        raise _not_a_sweep(study, url, "; pick another --study-name")
    if theirs is None:
        study.set_user_attr(ATTR, mine)
    elif json.dumps(theirs, sort_keys=True) != json.dumps(mine, sort_keys=True):
        what = next(k for k in mine if json.dumps(theirs.get(k), sort_keys=True)
                    != json.dumps(mine[k], sort_keys=True))
        word = {"space": "another space", "base": "another base experiment"}.get(what,
                                                                                 f"another {what}")
        raise ConfigError(f"study {name!r} in {redact(url)} was created with {word}; pick "
                          "another --study-name (or delete the study)")
    return study


def load_study(url: str, name: str) -> Any:
    """An existing sweep, for ``show`` and ``best`` (made by ``forcerl sweep``, any space)."""
    import optuna

    from forcerl_cli.experiments.optuna_storage import DatabaseError, open_storage, redact

    _quiet_optuna()
    storage = open_storage(url)
    try:
        study = optuna.load_study(study_name=name, storage=storage)
    except KeyError:
        names = [s.study_name for s in optuna.get_all_study_summaries(storage)]
        hint = f" (studies there: {', '.join(names)})" if names else ""
        raise DatabaseError(f"no study {name!r} in {redact(url)}{hint}") from None
    if ATTR not in study.user_attrs:
        raise _not_a_sweep(study, url)
    return study


def _not_a_sweep(study: Any, url: str, hint: str = "") -> ConfigError:
    from forcerl_cli.experiments.optuna_storage import redact

    other = other_kind(study, SWEEP_MARK)
    what = f" (it holds {other})" if other else ""
    return ConfigError(f"study {study.study_name!r} in {redact(url)} was not made by forcerl "
                       f"sweep{what}{hint}")


def _states(study: Any) -> dict[str, int]:
    out: dict[str, int] = {}
    for t in study.get_trials(deepcopy=False):
        out[t.state.name] = out.get(t.state.name, 0) + 1
    return out


def _active(study: Any) -> tuple[int, int, int]:
    """(non-failed trials, waiting, running)."""
    from optuna.trial import TrialState

    trials = study.get_trials(deepcopy=False)
    active = sum(t.state != TrialState.FAIL for t in trials)
    waiting = sum(t.state == TrialState.WAITING for t in trials)
    running = sum(t.state == TrialState.RUNNING for t in trials)
    return active, waiting, running


def _objective(spec: SweepSpec, say: Callable[[str], None],
               stop: list[bool]) -> Callable[[Any], float]:
    """Optuna's objective of the sweep: one seed group per trial, trained in rungs."""
    from forcerl_cli.experiments.cells import StopCellError, train_in_rungs
    from forcerl_cli.experiments.optuna_storage import INTERRUPTED, worker_tag

    def objective(trial: Any) -> float:
        trial.set_user_attr("worker", worker_tag(trial.number))
        _refuse_unwanted(trial, spec, stop[0], INTERRUPTED)
        values = _suggest(trial, spec)
        try:
            cfg = spec.config(values)
        except ConfigError as exc:
            trial.set_user_attr("invalid", exc.problems[0])
            raise InvalidTrialError(exc.problems[0]) from None
        folder = _trial_folder(trial, spec, say)

        def on_rung(episodes: int, mean: float, last: bool) -> None:
            trial.report(mean, episodes)
            if not last and trial.should_prune():
                raise StopCellError

        t0 = time.perf_counter()
        try:
            result = train_in_rungs(cfg, list(spec.seeds), folder, rung=spec.rung,
                                    rung_starts=spec.rung_starts, on_rung=on_rung,
                                    extra={"sweep_trial": trial.number, "params": values},
                                    command=spec.command)
        except KeyboardInterrupt:  # the runs saved their checkpoints; the trial fails
            trial.set_user_attr("failure", INTERRUPTED)
            raise
        trial.set_user_attr("wall_seconds", round(time.perf_counter() - t0, 3))
        return _scored(trial, spec, result, say)

    return objective


def _refuse_unwanted(trial: Any, spec: SweepSpec, stopped: bool, interrupted: str) -> None:
    """A trial that must not run: after a signal (it fails unstarted), or past the study's
    number of trials (another worker took the last)."""
    from optuna.trial import TrialState

    if stopped:
        trial.set_user_attr("failure", interrupted)
        raise KeyboardInterrupt
    earlier = [t for t in trial.study.get_trials(deepcopy=False)
               if t.number < trial.number and t.state != TrialState.FAIL]
    if len(earlier) >= spec.trials:
        trial.set_user_attr("surplus", True)
        raise SurplusTrialError(f"the study has its {spec.trials} trials")


def _suggest(trial: Any, spec: SweepSpec) -> dict[str, Any]:
    """The trial's value of every key of the space."""
    values: dict[str, Any] = {}
    for p in spec.space.params:
        if p.kind == "categorical":
            values[p.key] = trial.suggest_categorical(p.key, list(p.choices))
        elif p.kind == "int":
            values[p.key] = trial.suggest_int(p.key, int(p.low), int(p.high),
                                              step=int(p.step or 1), log=p.log)
        else:
            values[p.key] = trial.suggest_float(p.key, p.low, p.high, step=p.step, log=p.log)
    return values


def _trial_folder(trial: Any, spec: SweepSpec, say: Callable[[str], None]) -> Path:
    """The trial's own folder (never one holding an earlier run), recorded on the trial; a
    retry of a failed trial says whose."""
    folder = claim_folder(Path(spec.folder) / "trials" / f"{trial.number:04d}")
    if folder.name != f"{trial.number:04d}":
        say(f"trial {trial.number}: trials/{trial.number:04d} holds an earlier run (a "
            f"lost storage, or another with this study name); its runs go to {folder}")
    trial.set_user_attr("folder", str(folder.resolve()))
    retry_of = trial.study._storage.get_trial(trial._trial_id).system_attrs.get(
        "failed_trial")
    if retry_of is not None:  # a copy of a failed trial: its attributes came along
        trial.set_user_attr("retry_of", retry_of)
        trial.set_user_attr("failure", None)
    return folder


def _scored(trial: Any, spec: SweepSpec, result: Any, say: Callable[[str], None]) -> float:
    """The trial's value from its seeds' result (0 for a numerical failure; pruned raises)."""
    import optuna

    s = result.summary()
    for k in ("mean_success", "success_per_seed", "episodes_done", "episodes_to_95",
              "train_seconds", "eval_seconds"):
        trial.set_user_attr(k, s[k])
    e95 = s["episodes_to_95"]
    tag = f"trial {trial.number}: "
    if result.error:
        trial.set_user_attr("error", result.error)
        say(tag + f"numerical failure ({result.error.splitlines()[0]}); scored 0")
        return 0.0
    if result.stopped:
        say(tag + f"pruned at {s['episodes_done']} episodes, success "
            f"{s['mean_success']:.1%}")
        raise optuna.TrialPruned()
    value = score(spec.objective, s["mean_success"], s["success_per_seed"], e95)
    say(tag + f"success {s['mean_success']:.1%} after {s['episodes_done']} episodes"
        f" (95 % at {e95 if e95 else '-'}) value {value:.5f}")
    return value


def claim_folder(folder: Path) -> Path:
    """``folder``, made here and now (``mkdir``, atomic: one process wins it), or, when it
    exists (it holds another trial's runs: the study's storage was lost, or another storage
    has a study of this name), the first free ``folder-2``, ``folder-3``...: a folder that
    holds a run is never reused."""
    from forcerl_cli.errors import StorageError

    folder.parent.mkdir(parents=True, exist_ok=True)
    for k in range(1, 10_000):
        candidate = folder if k == 1 else folder.with_name(f"{folder.name}-{k}")
        try:
            candidate.mkdir()
        except FileExistsError:
            continue
        return candidate
    raise StorageError(f"{folder}: no free folder for this trial")


def check_space_resources(spec: SweepSpec, folder: Path | None = None) -> None:
    """Refuse, before any trial, a space whose range can exceed the memory limit or the
    free disk (``resources.check_runs`` of every corner of the space: each range at its
    low and its high, each choice; a value breaking a cross-field rule is skipped), one
    line naming the keys of the worst corner."""
    import itertools

    from forcerl_cli.io import resources

    def ends(p: Any) -> list[Any]:
        if p.kind == "categorical":
            return list(p.choices)
        if p.kind == "int":
            return [int(p.low), int(p.high)]
        return [p.low, p.high]

    options = [ends(p) for p in spec.space.params]
    corners: Any = itertools.product(*options)
    if math.prod(len(o) for o in options) > 4096:  # each key alone at its ends
        base = [o[0] for o in options]
        corners = [tuple(base[:i] + [v] + base[i + 1:]) for i, o in enumerate(options)
                   for v in o]
    worst: tuple[int, dict[str, Any], Any] | None = None
    for corner in corners:
        values = dict(zip((p.key for p in spec.space.params), corner, strict=True))
        try:
            cfg = spec.config(values)
        except ConfigError:
            continue
        total = resources.training_estimate(cfg, cfg.episodes.count).total
        if worst is None or total > worst[0]:
            worst = (total, values, cfg)
    if worst is None:
        return
    _, values, cfg = worst
    where = ", ".join(f"{k}={v}" for k, v in values.items())
    resources.check_runs(cfg, cfg.episodes.count, len(spec.seeds),
                         folder or Path(spec.folder),
                         f"the sweep's space (at {where}), training one trial")


def run_worker(spec: SweepSpec, url: str, name: str, say: Callable[[str], None],
               poll: float = 1.0) -> None:
    """Work on study ``name`` until it holds ``spec.trials`` finished trials and none is
    running or waiting (``optuna_storage.work``: a dead worker's trial is failed and
    requeued, then run here; a signal fails the running trial, whose runs keep their
    checkpoints, and raises ``KeyboardInterrupt``; the same command continues the sweep)."""
    from forcerl_cli.experiments.optuna_storage import work

    def pending(study: Any) -> bool:
        active, waiting, _ = _active(study)
        return bool(waiting) or active < spec.trials

    work(lambda: open_study(spec, url, name), lambda stop: _objective(spec, say, stop),
         pending, url, say, catch=(SurplusTrialError, InvalidTrialError), poll=poll)


def _child(spec: SweepSpec, url: str, name: str, quiet: bool) -> None:
    """A ``--jobs`` worker process (``workers.run_alongside``), its progress on stderr."""
    say = (lambda m: None) if quiet else (lambda m: print(m, file=sys.stderr, flush=True))
    run_worker(spec, url, name, say)


def run_sweep(spec: SweepSpec, url: str, name: str, jobs: int = 1,
              say: Callable[[str], None] = lambda m: None, quiet: bool = False,
              header: str | None = None) -> Any:
    """Run ``jobs`` workers on this machine (this process and ``jobs - 1`` spawned ones);
    return the study."""
    check_space_resources(spec)  # a space that can exceed the limits: refused up front
    study = open_study(spec, url, name)  # errors (storage, space) before anything starts
    if header:
        say(header)
    from forcerl_cli.runs import workers

    bad = workers.run_alongside(jobs, _child, (spec, url, name, quiet),
                                lambda: run_worker(spec, url, name, say))
    if bad:
        raise ForcerlError(f"a sweep worker exited with status {bad[0]}")
    return study


def finished(study: Any) -> list[Any]:
    """Complete trials, best first."""
    from optuna.trial import TrialState

    done = study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))
    return sorted(done, key=lambda t: (-(t.value if t.value is not None else -math.inf),
                                       t.number))


def state_counts(study: Any) -> dict[str, int]:
    counts = _states(study)
    surplus = sum(1 for t in study.get_trials(deepcopy=False) if t.user_attrs.get("surplus"))
    if surplus:
        counts["surplus (not run)"] = surplus
    return counts

