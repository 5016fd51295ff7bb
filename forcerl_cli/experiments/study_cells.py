"""Studies as cells: every (experiment, seed) pair trained and evaluated by one worker.

Locally (``run_cells_local``) one process pool runs every cell of every entry: a cell trains
its run and tests its greedy policy in the worker, so training and evaluation of different
seeds overlap on all cores and nothing waits for a whole entry.  On Linux the pool forks from
a parent that has loaded the compiled kernels once (a tiny warm-up), so no worker imports
numba or reads the kernel cache again; elsewhere it spawns.  Workers take the cells longest
first (``cell_order``), locally and from a storage alike.

With a storage (``run_cells_distributed``) the cells are an Optuna study used as a work
queue: the process that creates the study enqueues one waiting trial per cell; every
``forcerl study ... --storage URL --study-name NAME`` process, on any machine, takes waiting
trials (the storage hands each to one process), runs the cell and stores its result in the
trial's user attributes.  A worker that dies mid-cell is failed and its cell queued again
(``optuna_storage``).  When no cell is waiting or running, each process writes the table of
all cells.  Each entry's folder is a seed group (``SeedGroup.shared``): every worker writes its
``group.json`` and every seed's episode-0 folder before its first cell and rewrites
``group.json`` under the group's lock after each cell, so ``forcerl evaluate GROUP`` works
however the study ends.
"""

from __future__ import annotations

import dataclasses
import json
import math
import multiprocessing
import os
import sys
import threading
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

from forcerl_cli.config import ExperimentConfig
from forcerl_cli.errors import ConfigError
from forcerl_cli.experiments.optuna_storage import STUDY_MARK, other_kind
from forcerl_cli.experiments.study import StudyEntry
from forcerl_cli.learners.select import is_tabular
from forcerl_cli.runs.folder import RunStatus

ATTR = STUDY_MARK
STUDY_FILE = "study.json"


def run_cell(raw: dict[str, Any], run_dir: str, episodes: int,
             n_starts: int | None, command: str = "") -> dict[str, Any]:
    """Train one seed into ``run_dir`` and test its greedy policy; return the cell's row
    (status ``created`` when the study was stopped before the cell began)."""
    from forcerl_cli.evaluation.protocol import eval_name, parse_policy, write_evaluation
    from forcerl_cli.learners.select import greedy_result, learner_for
    from forcerl_cli.runs import workers
    from forcerl_cli.runs.training import train_new

    cfg = ExperimentConfig.from_mapping(raw, source=f"{run_dir}/config.yaml")
    run = Path(run_dir)
    if workers.stop_requested():
        return {"seed": cfg.seed, "run_dir": run_dir, "status": RunStatus.CREATED.value,
                "episodes_done": 0}
    from forcerl_cli.io import resources

    resources.check_runs(cfg, episodes, 1, run, f"training {cfg.name} (seed {cfg.seed})")
    with workers.busy():
        if _holds_run(run):  # a cell interrupted earlier: continued, never retrained
            s, learner = _continue_cell(run, cfg, episodes, command)
        else:
            learner = learner_for(cfg)
            s = train_new(run, cfg, episodes, learner=learner, command=command,
                          checkpoint_seconds=math.inf, should_stop=workers.stop_requested)
    if s.status != RunStatus.COMPLETED:  # stopped: checkpointed, not evaluated
        return {"seed": cfg.seed, "run_dir": run_dir, "status": s.status,
                "episodes_done": s.episodes_done}
    policy = parse_policy("greedy", cfg.control.n_actions)
    t0 = time.perf_counter()
    r = greedy_result(learner, n_starts)
    eval_seconds = time.perf_counter() - t0
    from forcerl_cli.runs.evaluations import read_evaluations

    # the curve travels with the cell: a distributed study's rows are built by a process
    # that may not see this machine's run folders
    curve = {k: [float(v) for v in col] for k, col in read_evaluations(run).items()
             if k in ("episode", "env_steps", "success_rate")}
    write_evaluation(run / "eval" / eval_name(policy, lookup=r.lookup), [r],
                     {"run_dir": run_dir, "seed": cfg.seed, "episodes_done": s.episodes_done})
    return {"seed": cfg.seed, "run_dir": run_dir, "episodes_done": s.episodes_done,
            "env_steps": s.env_steps, "peak_rss_mib": s.peak_rss_mib,
            "curve": curve,
            "success_rate": r.success_rate, "success_ci95": list(r.success_ci95),
            "n_starts": r.n_starts, "train_seconds": s.train_seconds,
            "eval_seconds": round(eval_seconds, 4), "substeps": s.substeps,
            "status": RunStatus.COMPLETED.value}


def _check_resources(cfgs: list[ExperimentConfig], runs_dir: Path) -> None:
    from forcerl_cli.io import resources

    for c in cfgs:
        resources.check_runs(c, c.episodes.count, 1, runs_dir, f"training {c.name}")


def _holds_run(run: Path) -> bool:
    """Whether ``run`` already holds (part of) a run: its config, run.json or rows."""
    from forcerl_cli.io import storage

    return any((run / f).exists() or (run / f).is_symlink()
               for f in (storage.RUN_FILE, "config.yaml", "episodes.csv"))


def _continue_cell(run: Path, cfg: ExperimentConfig, episodes: int, command: str
                   ) -> tuple[Any, Any]:
    """The cell's run left in ``run`` by an interrupted worker, continued to ``episodes``
    (``RunFolder.open``: rows past its checkpoint dropped, so no episode and no curve point
    is written twice); a folder that holds another run (another config: another study
    under the same name, a lost storage) or more episodes is refused, never reused."""
    from forcerl_cli.runs import workers
    from forcerl_cli.runs.folder import RunFolder
    from forcerl_cli.runs.training import train_run

    with RunFolder.open(run, command=command) as folder:
        learner = folder.learner
        same = json.dumps(folder.cfg.to_mapping(), sort_keys=True) == \
            json.dumps(cfg.to_mapping(), sort_keys=True)
        if not same or learner.episodes_done > episodes:
            raise ConfigError(
                f"{run}: holds another run (experiment {folder.cfg.name!r} with another "
                f"config or budget, {learner.episodes_done} episodes done), not this "
                "study's cell; a study never reuses a run folder: pick another "
                "--study-name or --runs-dir, or move the folder away")
        s = train_run(folder, learner, episodes - learner.episodes_done,
                      checkpoint_seconds=math.inf, should_stop=workers.stop_requested)
    return s, learner


def entry_row(entry: StudyEntry, cfg: ExperimentConfig, group: Path, cells: list[dict[str, Any]],
              wall_seconds: float) -> dict[str, Any]:
    """The study row of one entry from its cells (the keys ``study.format_rows`` prints)."""
    from forcerl_cli.evaluation.stats import mean_t_interval

    cells = sorted(cells, key=lambda c: c["seed"])
    if RunStatus.of_all(c["status"] for c in cells) != RunStatus.COMPLETED:
        return {"label": entry.label, "experiment": cfg.name, "overrides": list(entry.overrides),
                "group": str(group), "seeds": [c["seed"] for c in cells],
                "status": RunStatus.INTERRUPTED.value, "episodes": cfg.episodes.count,
                "episodes_done_per_seed": [c["episodes_done"] for c in cells],
                "wall_seconds": wall_seconds}
    from forcerl_cli.experiments.study import learning_speed

    rates = [c["success_rate"] for c in cells]
    mean, lo, hi = mean_t_interval(rates)
    n = cfg.episodes.count  # an SB3 run with n_envs copies may end a few episodes past it
    return {
        "label": entry.label, "experiment": cfg.name, "overrides": list(entry.overrides),
        "group": str(group), "seeds": [c["seed"] for c in cells], "episodes": n,
        "success_mean": mean, "success_ci95": [max(0.0, lo), min(1.0, hi)],
        "success_per_seed": rates, "n_starts": cells[0]["n_starts"],
        "simulated_seconds_max": n * cfg.episodes.steps * cfg.simulation.step_duration,
        "simulated_seconds": sum(c["substeps"] for c in cells) / len(cells) * cfg.simulation.dt,
        "train_seconds_per_seed": sum(c["train_seconds"] for c in cells) / len(cells),
        "eval_seconds_per_seed": sum(c["eval_seconds"] for c in cells) / len(cells),
        "wall_seconds": wall_seconds, "status": RunStatus.COMPLETED.value,
        "algorithm": cfg.learning.algorithm,
        "observation": "table" if is_tabular(cfg) else cfg.learning.observation,
        "env_steps_per_seed": sum(c.get("env_steps", 0) for c in cells) / len(cells),
        "peak_rss_mib": max(c.get("peak_rss_mib") or 0.0 for c in cells),
    } | learning_speed([c["curve"] for c in cells], rates)


def _write_group_summary(group: Path, cfg: ExperimentConfig, row: dict[str, Any],
                         cells: list[dict[str, Any]]) -> None:
    from forcerl_cli.io import storage

    folder = group / "eval" / "greedy"
    folder.mkdir(parents=True, exist_ok=True)
    summary = {"group": str(group), "experiment": cfg.name, "policy": "greedy",
               "seeds": [{k: c[k] for k in ("seed", "episodes_done", "success_rate",
                                            "success_ci95", "n_starts")} for c in cells],
               "mean_success_rate": row["success_mean"],
               "mean_success_ci95": row["success_ci95"], "success_rate": row["success_mean"],
               "n_starts": row["n_starts"], "n_seeds": len(cells)}
    storage.write_text_atomic(folder / "summary.json", json.dumps(summary, indent=2) + "\n")


def _warm_kernels() -> None:
    """Load every compiled kernel a cell uses (one episode, one probe start, one test start)."""
    from forcerl_cli.config import load_experiment
    from forcerl_cli.evaluation.during_training import TableProbe
    from forcerl_cli.evaluation.protocol import evaluate, parse_policy
    from forcerl_cli.rl.learning import AgentState, train

    cfg = load_experiment("fast", ["episodes.steps=1", "evaluation.duration=0.5"])
    agent = AgentState.new(cfg)
    for _ in train(cfg, agent, 1):
        pass
    TableProbe(cfg, 1).successes(agent.guide)
    evaluate(cfg, parse_policy("greedy", cfg.control.n_actions), guide=agent.guide, n_starts=1)


def _pool_context() -> Any:
    """fork after loading the kernels (Linux, single-threaded parent), else spawn."""
    if sys.platform.startswith("linux") and threading.active_count() == 1:
        _warm_kernels()
        return multiprocessing.get_context("fork")
    return multiprocessing.get_context("spawn")


def _configs(entries: list[StudyEntry], episodes: int | None) -> list[ExperimentConfig]:
    from forcerl_cli.experiments.study import study_eval_every

    cfgs = [e.config() for e in entries]  # a bad entry fails before anything is trained
    if episodes:
        cfgs = [dataclasses.replace(c, episodes=dataclasses.replace(c.episodes, count=episodes))
                for c in cfgs]
    # the evaluation during training, for the curves and the episodes to 50/80/95 %:
    # 20 points per run unless the entry says otherwise
    return [c if c.evaluation.eval_every != 0 else dataclasses.replace(
        c, evaluation=dataclasses.replace(
            c.evaluation, eval_every=study_eval_every(c.episodes.count))) for c in cfgs]


def cell_order(cfgs: list[ExperimentConfig], n_seeds: int) -> list[int]:
    """The flat cell indices (entry-major) in the order workers should take them: longest
    first (an SB3 learner before the table, then by the most substeps an entry can simulate),
    so that short cells fill the cores at the end rather than one long cell running alone
    (longest-processing-time-first scheduling).  Results do not depend on the order."""

    def cost(i: int) -> tuple[bool, float]:
        c = cfgs[i // n_seeds]
        substeps = c.episodes.count * c.episodes.steps * c.simulation.step_duration \
            / c.simulation.dt
        return not is_tabular(c), substeps

    return sorted(range(len(cfgs) * n_seeds), key=cost, reverse=True)


def _draw_curves(rows: list[dict[str, Any]], path: Path) -> None:
    from forcerl_cli.viz.figures import study_curves

    study_curves(rows, path)


def _drawer_main(parent_pid: int, inbox: Any) -> None:
    """The figure process: imports matplotlib while the parent loads the kernels (on the
    core that leaves idle), then draws the curves from the rows the parent sends."""
    from forcerl_cli.runs import workers as wk

    wk.follow_parent(parent_pid)
    from forcerl_cli.viz import figures

    figures._plt()
    msg = inbox.get()
    if msg is not None:
        _draw_curves(msg[0], Path(msg[1]))


class _Drawer:
    """``success_curves.png`` drawn by a process forked before the kernels load, so that the
    matplotlib import overlaps the warm-up (Linux); elsewhere drawn in this process."""

    def __init__(self) -> None:
        self.proc: Any = None
        if sys.platform.startswith("linux") and threading.active_count() == 1:
            ctx = multiprocessing.get_context("fork")
            self.inbox = ctx.SimpleQueue()  # no feeder thread: the pool may still fork
            self.proc = ctx.Process(target=_drawer_main, args=(os.getpid(), self.inbox),
                                    daemon=True, name="forcerl-figure")
            self.proc.start()

    def draw(self, rows: list[dict[str, Any]], path: Path) -> None:
        if self.proc is not None:
            self.inbox.put((rows, str(path)))
            self.proc.join()
            self.proc, ok = None, self.proc.exitcode == 0
            if ok and path.exists():
                return
        _draw_curves(rows, path)  # no drawer, or it failed: draw here

    def close(self) -> None:
        if self.proc is not None:
            self.inbox.put(None)
            self.proc.join()
            self.proc = None


def _finish(entries: list[StudyEntry], cfgs: list[ExperimentConfig], groups: list[Path],
            results: dict[tuple[int, int], dict[str, Any]], seeds: list[int], folder: Path,
            wall: float, extra: dict[str, Any] | None = None,
            draw: Callable[[list[dict[str, Any]], Path], Any] = _draw_curves,
            command: str = "") -> list[dict[str, Any]]:
    rows = []
    for i, (e, cfg, group) in enumerate(zip(entries, cfgs, groups, strict=True)):
        cells = [results[(i, s)] for s in seeds]
        if all(c["status"] == RunStatus.CREATED for c in cells):
            continue  # stopped before this entry began: no row, as a sequential study
        row = entry_row(e, cfg, group, cells, wall)
        if group.exists() and row["status"] == RunStatus.COMPLETED:
            _write_group_summary(group, cfg, row, cells)
        rows.append(row)
    status = RunStatus.of_all([r["status"] for r in rows]) if len(rows) == len(entries) \
        else RunStatus.INTERRUPTED
    curves = [r for r in rows if "curve" in r]
    if curves:  # none when every entry was interrupted
        draw(curves, folder / "success_curves.png")
    _write_study(folder, seeds, command, status, entries, rows, extra)
    return rows


def _write_study(folder: Path, seeds: list[int], command: str, status: RunStatus,
                 entries: list[StudyEntry], rows: list[dict[str, Any]],
                 extra: dict[str, Any] | None) -> None:
    from forcerl_cli.io import storage

    storage.write_text_atomic(folder / STUDY_FILE, json.dumps(
        {"seeds": seeds, "command": command, "status": status.value,
         "entries": [e.label for e in entries], "rows": rows} | (extra or {}),
        indent=2) + "\n")


def run_cells_local(entries: list[StudyEntry], seeds: list[int], runs_dir: Path,
                    n_starts: int | None = None, episodes: int | None = None,
                    workers: int | None = None, progress: Callable[[str], None] | None = None,
                    command: str = "") -> tuple[Path, list[dict[str, Any]]]:
    """Every cell of every entry in one process pool; write ``study.json``.

    A study stopped by Ctrl-C, SIGTERM or SIGHUP leaves every cell resumable: a running
    cell saves its checkpoint, a cell not yet begun gets its folder at episode 0, and each
    group's ``group.json`` records every seed's status and episodes.  The same command then
    continues that study (``_interrupted_study``: the same entries, configs, seeds and
    starts) in its folders; no cell is trained twice."""
    from forcerl_cli.runs.signals import stop_on_sigint

    cfgs = _configs(entries, episodes)
    _check_resources(cfgs, runs_dir)  # every cell's estimate, before any starts
    t0 = time.perf_counter()
    ident = _identity(entries, cfgs, seeds, n_starts)
    with _LocalStudy.open(Path(runs_dir), entries, cfgs, seeds, ident, command,
                          progress) as study:
        groups = [g.folder for g in study.groups]
        jobs = [((i, s), (dataclasses.replace(c, seed=s).to_mapping(), str(g / f"s{s}"),
                          c.episodes.count, n_starts, command))
                for i, (c, g) in enumerate(zip(cfgs, groups, strict=True)) for s in seeds]
        jobs = [jobs[k] for k in cell_order(cfgs, len(seeds))]
        n = max(1, min(workers or os.cpu_count() or 1, len(jobs)))
        if progress:
            progress(f"{len(jobs)} cells ({len(entries)} experiments x {len(seeds)} seeds) on "
                     f"{n} workers")
        results: dict[tuple[int, int], dict[str, Any]] = {}
        if n == 1:
            with stop_on_sigint() as stop:
                for key, job in jobs:
                    results[key] = _not_begun(job) if stop[0] else run_cell(*job)
            return study.folder, study.finish(results, time.perf_counter() - t0)
        from forcerl_cli.runs import workers as wk

        drawer = _Drawer()
        try:
            ctx = _pool_context()
            stop_event = ctx.Event()
            pool = ProcessPoolExecutor(max_workers=n, mp_context=ctx, initializer=wk.init,
                                       initargs=(os.getpid(), stop_event))
            with stop_on_sigint(lambda signum: stop_event.set()), pool:
                futures = {key: pool.submit(run_cell, *job) for key, job in jobs}
                results = {key: f.result() for key, f in futures.items()}
            rows = study.finish(results, time.perf_counter() - t0, draw=drawer.draw)
        finally:
            drawer.close()
        return study.folder, rows


def _not_begun(job: tuple[Any, ...]) -> dict[str, Any]:
    """The row of a cell the study was stopped before (``run_cell``'s, status created)."""
    return {"seed": int(job[0]["seed"]), "run_dir": job[1], "status": RunStatus.CREATED.value,
            "episodes_done": 0}



def _study_key(ident: dict[str, Any]) -> str:
    """A study's identity (entries, their configs, seeds, starts) as one digest."""
    import hashlib

    return hashlib.sha256(json.dumps(ident, sort_keys=True).encode()).hexdigest()[:16]


@dataclasses.dataclass
class _LocalStudy:
    """A local study's folder (``runs/studies/<stamp>/``, locked while it runs), its groups
    and ``study.json``; an interrupted one with the same identity is continued."""

    folder: Path
    groups: list[Any]
    entries: list[StudyEntry]
    cfgs: list[ExperimentConfig]
    seeds: list[int]
    key: str
    command: str
    lock: Any

    @classmethod
    def open(cls, runs_dir: Path, entries: list[StudyEntry], cfgs: list[ExperimentConfig],
             seeds: list[int], ident: dict[str, Any], command: str,
             progress: Callable[[str], None] | None) -> _LocalStudy:
        from forcerl_cli.io import storage
        from forcerl_cli.runs.groups import RUNNING, SeedGroup

        key = _study_key(ident)
        found = _interrupted_study(runs_dir / "studies", key, cfgs, seeds, command)
        if found is not None:
            folder, lock, groups = found
            if progress:
                progress(f"continuing the interrupted study {folder}")
        else:
            folder = storage.new_stamped_dir(runs_dir / "studies")
            lock = _study_lock(folder, command)
            groups = [SeedGroup.create(runs_dir, c, seeds, c.episodes.count, command,
                                       extra=RUNNING) for c in cfgs]
        study = cls(folder, groups, entries, cfgs, seeds, key, command, lock)
        study._write(RunStatus.RUNNING, [])
        return study

    def __enter__(self) -> _LocalStudy:
        return self

    def __exit__(self, *exc: object) -> None:
        self.lock.release()

    def finish(self, results: dict[tuple[int, int], dict[str, Any]], wall: float,
               draw: Callable[[list[dict[str, Any]], Path], Any] = _draw_curves
               ) -> list[dict[str, Any]]:
        """The rows; every group's ``group.json`` finished (a cell never begun gets its run
        at episode 0 first) and ``study.json`` written."""
        for i, group in enumerate(self.groups):
            cells = {s: results[(i, s)] for s in self.seeds}
            begun = {s: c for s, c in cells.items() if c["status"] != RunStatus.CREATED}
            if len(begun) == len(cells):
                group.finish(list(cells.values()))
            else:
                group.stopped(begun, self.command)
        rows = _finish(self.entries, self.cfgs, [g.folder for g in self.groups], results,
                       self.seeds, self.folder, wall, draw=draw, command=self.command,
                       extra=self._extra())
        return rows

    def _extra(self) -> dict[str, Any]:
        return {"identity": self.key, "groups": [str(g.folder) for g in self.groups]}

    def _write(self, status: RunStatus, rows: list[dict[str, Any]]) -> None:
        _write_study(self.folder, self.seeds, self.command, status, self.entries, rows,
                     self._extra())


def _study_lock(folder: Path, command: str) -> Any:
    from forcerl_cli.io.lock import RunLock

    return RunLock(folder, command).acquire()


def _interrupted_study(studies: Path, key: str, cfgs: list[ExperimentConfig], seeds: list[int],
                       command: str) -> tuple[Path, Any, list[Any]] | None:
    """The newest local study in ``studies`` with identity ``key`` that was interrupted (or
    killed: ``running``, its lock free) and whose groups are all still there, locked for
    this process; None if there is none."""
    from forcerl_cli.errors import ForcerlError
    from forcerl_cli.runs.groups import SeedGroup

    candidates = sorted(studies.glob(f"*/{STUDY_FILE}"), reverse=True) \
        if studies.is_dir() else []
    for path in candidates:
        try:
            saved = json.loads(path.read_text())
            if not isinstance(saved, dict) or saved.get("identity") != key or \
                    saved.get("status") not in (RunStatus.INTERRUPTED, RunStatus.RUNNING) or \
                    len(saved["groups"]) != len(cfgs):
                continue
            lock = _study_lock(path.parent, command)
            try:
                groups = [SeedGroup.reopen(Path(g), c, seeds)
                          for g, c in zip(saved["groups"], cfgs, strict=True)]
            except BaseException:
                lock.release()
                raise
        except (OSError, ValueError, KeyError, TypeError, ForcerlError):
            continue  # unreadable, moved, or in use by another process: not this one
        return path.parent, lock, groups
    return None


# -- distributed ---------------------------------------------------------------------------
def _identity(entries: list[StudyEntry], cfgs: list[ExperimentConfig], seeds: list[int],
              n_starts: int | None) -> dict[str, Any]:
    return {"entries": [e.label for e in entries], "configs": [c.to_mapping() for c in cfgs],
            "seeds": seeds, "n_starts": n_starts}


def _open_queue(url: str, name: str, ident: dict[str, Any], order: list[int],
                heartbeat: float) -> Any:
    import optuna

    from forcerl_cli.experiments.optuna_storage import DatabaseError, open_storage, redact
    from forcerl_cli.experiments.sweep import _quiet_optuna

    _quiet_optuna()
    storage = open_storage(url, heartbeat)
    try:
        study = optuna.create_study(study_name=name, storage=storage)
        for i in order:
            study.enqueue_trial({"cell": i})
        study.set_user_attr(ATTR, ident)  # the marker: the queue is complete
        return study
    except optuna.exceptions.DuplicatedStudyError:
        study = optuna.load_study(study_name=name, storage=storage)
        other = other_kind(study, ATTR)
        if other:
            raise ConfigError(f"study {name!r} in {redact(url)} is {other}, not a study's "
                              "cells; pick another --study-name") from None
    except Exception as exc:
        raise DatabaseError(f"storage {redact(url)}: {str(exc).splitlines()[0]}",
                            field="storage") from None
    deadline = time.monotonic() + 60
    while (theirs := study.user_attrs.get(ATTR)) is None:  # its creator is still enqueueing
        if time.monotonic() > deadline:
            raise DatabaseError(f"study {name!r} in {redact(url)} has no forcerl study cells")
        time.sleep(0.5)
    if json.dumps(theirs, sort_keys=True) != json.dumps(ident, sort_keys=True):
        raise ConfigError(f"study {name!r} in {redact(url)} holds another study (other "
                          "experiments, seeds or starts); pick another --study-name")
    return study


def _cell_worker(url: str, name: str, ident: dict[str, Any], runs_dir: str,
                 jobs_meta: list[tuple[dict[str, Any], str, int, int | None, str]],
                 order: list[int],
                 heartbeat: float, say: Callable[[str], None] = lambda m: None) -> None:
    """Take waiting cells until none is waiting or running (``order``: ``cell_order``, in
    which the creator of the study enqueues them), in ``optuna_storage.work``: a signal
    stops the running cell's run at its next chunk with its checkpoint saved, queues the
    cell again, fails its trial (user attribute ``failure``) and raises
    ``KeyboardInterrupt``."""
    from optuna.trial import TrialState

    from forcerl_cli.experiments.optuna_storage import INTERRUPTED, work, worker_tag
    from forcerl_cli.experiments.sweep import SurplusTrialError

    def objective_for(stop: list[bool]) -> Callable[[Any], float]:
        def objective(trial: Any) -> float:
            study = trial.study
            trial.set_user_attr("worker", worker_tag(trial.number))
            fixed = study._storage.get_trial(trial._trial_id).system_attrs.get(
                "fixed_params", {})
            if "cell" not in fixed:  # asked when the last waiting cell went to another worker
                trial.set_user_attr("surplus", True)
                raise SurplusTrialError("no cell left")
            i = int(trial.suggest_int("cell", 0, len(jobs_meta) - 1))
            raw, run_dir, episodes, n_starts, command = jobs_meta[i]
            trial.set_user_attr("folder", str(Path(run_dir).resolve()))
            row = None
            try:
                if not stop[0]:
                    row = run_cell(raw, run_dir, episodes, n_starts, command)
            finally:  # the cell's group.json says how far every seed got, however it ended
                groups[str(Path(run_dir).parent)].refresh(
                    command, stopped=row is None or row["status"] != RunStatus.COMPLETED)
            if row is None or row["status"] != RunStatus.COMPLETED:  # stopped by a signal
                study.enqueue_trial({"cell": i})  # first: the cell never lacks a trial
                trial.set_user_attr("failure", INTERRUPTED)
                raise KeyboardInterrupt
            trial.set_user_attr("cell", row)
            say(f"cell {i} (seed {row['seed']}): success {row['success_rate']:.1%}")
            return row["success_rate"]

        return objective

    def pending(study: Any) -> bool:
        return bool(study.get_trials(deepcopy=False, states=(TrialState.WAITING,)))

    groups: dict[str, Any] = {}

    def open_queue() -> Any:
        study = _open_queue(url, name, ident, order, heartbeat)
        groups.update(_share_groups(jobs_meta))  # before any cell: once the study is known
        return study

    work(open_queue, objective_for, pending, url, say, catch=(SurplusTrialError,))


def _share_groups(jobs_meta: list[tuple[dict[str, Any], str, int, int | None, str]]
                  ) -> dict[str, Any]:
    """Every entry's seed group of a distributed study (``SeedGroup.shared``: its
    ``group.json`` and every seed's folder at episode 0, under the group's lock), by folder."""
    from forcerl_cli.runs.groups import SeedGroup

    cells: dict[str, list[tuple[dict[str, Any], str, int, int | None, str]]] = {}
    for job in jobs_meta:
        cells.setdefault(str(Path(job[1]).parent), []).append(job)
    out = {}
    for folder, jobs in cells.items():
        raw, _, episodes, _, command = jobs[0]
        cfg = ExperimentConfig.from_mapping(raw, source=f"{folder}/config.yaml")
        out[folder] = SeedGroup.shared(Path(folder), cfg, [int(j[0]["seed"]) for j in jobs],
                                       episodes, command)
    return out


def _cell_child(loud: bool, *args: Any) -> None:
    """A ``--jobs`` worker process (``workers.run_alongside``): ``_cell_worker`` with its
    progress lines on stderr unless the command prints JSON."""
    say = (lambda m: print(m, file=sys.stderr, flush=True)) if loud else (lambda m: None)
    _cell_worker(*args, say=say)


def run_cells_distributed(entries: list[StudyEntry], seeds: list[int], runs_dir: Path,
                          url: str, name: str, n_starts: int | None = None,
                          episodes: int | None = None, jobs: int = 1, heartbeat: float = 10.0,
                          progress: Callable[[str], None] | None = None, command: str = ""
                          ) -> tuple[Path, list[dict[str, Any]]]:
    """Work on the cells of study ``name`` in ``url`` with ``jobs`` local workers until all
    are done (by any worker anywhere); write ``runs_dir/studies/NAME/study.json``."""
    from optuna.trial import TrialState

    from forcerl_cli.experiments.optuna_storage import redact

    if not name or "/" in name:
        raise ConfigError(f"--study-name {name!r}: must be non-empty, without '/'")
    cfgs = _configs(entries, episodes)
    _check_resources(cfgs, runs_dir)  # every cell's estimate, before any starts
    ident = _identity(entries, cfgs, seeds, n_starts)
    folder = Path(runs_dir) / "studies" / name
    groups = [folder / f"e{i}-{c.name}" for i, c in enumerate(cfgs)]
    meta = [(dataclasses.replace(c, seed=s).to_mapping(), str(g / f"s{s}"),
             c.episodes.count, n_starts, command) for c, g in zip(cfgs, groups, strict=True)
            for s in seeds]
    order = cell_order(cfgs, len(seeds))
    t0 = time.perf_counter()
    say = progress or (lambda m: None)
    _open_queue(url, name, ident, order, heartbeat)  # errors before any worker starts
    say(f"study {name!r} in {redact(url)}: {len(meta)} cells, {jobs} worker"
        f"{'s' if jobs > 1 else ''} here")
    from forcerl_cli.runs import workers

    args = (url, name, ident, str(runs_dir), meta, order, heartbeat)
    bad = workers.run_alongside(jobs, _cell_child, (progress is not None, *args),
                                lambda: _cell_worker(*args, say=say))
    if bad:
        raise ConfigError(f"a study worker exited with status {bad[0]}")
    study = _open_queue(url, name, ident, order, heartbeat)
    results = {}
    for t in study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,)):
        i = t.params["cell"]
        results[(i // len(seeds), seeds[i % len(seeds)])] = t.user_attrs["cell"]
    missing = len(meta) - len(results)
    if missing:
        raise ConfigError(f"study {name!r}: {missing} cells failed twice (see the failed "
                          "trials' 'failure' attribute)")
    for g in _share_groups(meta).values():  # every seed completed: group.json says so
        g.refresh(command)
    folder.mkdir(parents=True, exist_ok=True)
    rows = _finish(entries, cfgs, groups, results, seeds, folder, time.perf_counter() - t0,
                   {"storage": redact(url), "study_name": name}, command=command)
    return folder, rows
