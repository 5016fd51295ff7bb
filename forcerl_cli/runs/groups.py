"""Seed groups: one run per training seed, trained in parallel, evaluated together.

Layout of ``runs/<experiment>/<YYYYmmdd-HHMMSS>-seeds<spec>/``:

==============  ==============================================================
group.json      experiment, seeds, the run folders (relative), command line
s<seed>/        an ordinary run folder (``runs.folder``), resumable on its own
eval/<name>/    the group evaluation: every seed and the mean with a t-interval
==============  ==============================================================

A seed's folder appears when its worker begins it, whole (``training.create_whole``: filled
under a hidden temporary name, then renamed), with its episode-0 checkpoint and a status:
a folder that exists is always resumable.  ``group.json`` says ``status: running`` until
the group ends.

Ctrl-C, SIGTERM or SIGHUP stops every worker (``workers``): each running seed saves its
checkpoint, seeds not yet started are created at episode 0, and ``group.json`` records
``status: interrupted`` with each seed's real ``episodes_done``.  Every run folder is
resumable on its own.  A leader killed outright (SIGKILL) stops its workers too: each
running seed saves its checkpoint and no worker begins another seed, so a seed that had
not begun has no folder (``group.json`` still names it).
"""

from __future__ import annotations

import contextlib
import dataclasses
import fcntl
import json
import os
from collections.abc import Iterator
from concurrent.futures import FIRST_EXCEPTION, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from forcerl_cli.config import ExperimentConfig
from forcerl_cli.errors import CheckpointError, ConfigError
from forcerl_cli.io import storage
from forcerl_cli.io.outputs import NO_OUTPUTS, OutputOptions
from forcerl_cli.runs.folder import RunStatus, plan

GROUP_FILE = "group.json"
GROUP_LOCK = ".group.lock"
"""held (blocking) by whichever process of a distributed study rewrites ``group.json``"""
RUNNING = {"status": RunStatus.RUNNING.value}
"""``group.json``'s status while its leader trains (``finish`` records how it ended)"""


def parse_seeds(text: str) -> list[int]:
    """``'0-9'`` -> [0, ..., 9]; ``'1,4,7'`` and ``'0-2,8'`` work too."""
    seeds: list[int] = []
    try:
        for part in text.replace(" ", "").split(","):
            lo, dash, hi = part.partition("-")
            seeds.extend(range(int(lo), int(hi) + 1) if dash else [int(lo)])
    except ValueError:
        seeds = []
    if not seeds or min(seeds) < 0 or len(set(seeds)) != len(seeds):
        raise ConfigError(f"seeds {text!r}: must be distinct seeds >= 0 such as 0-9 or 1,4,7")
    return seeds


def group_spec(seeds: list[int]) -> str:
    """The seeds in a folder name: ``0-9`` for a range, else ``1_4_7``."""
    if seeds == list(range(seeds[0], seeds[-1] + 1)):
        return f"{seeds[0]}-{seeds[-1]}"
    return "_".join(map(str, seeds))


@dataclass
class SeedGroup:
    """A seed group's folder and ``group.json``: the one writer of both."""

    folder: Path
    cfg: ExperimentConfig
    seeds: list[int]
    manifest: dict[str, Any]

    @classmethod
    def create(cls, runs_dir: Path, cfg: ExperimentConfig, seeds: list[int], episodes: int,
               command: str, *, folder: Path | None = None, plan_runs: bool = False,
               extra: dict[str, Any] | None = None) -> SeedGroup:
        """A new group in ``folder`` (default ``runs_dir/<name>/<timestamp>-seeds<spec>``);
        the seeds' folders are created by whatever trains them (with ``plan_runs`` each
        gets its config and command at once, ``runs.folder.plan``)."""
        if folder is None:
            folder = storage.new_stamped_dir(Path(runs_dir) / cfg.name,
                                             f"-seeds{group_spec(seeds)}")
        group = cls(Path(folder), cfg, list(seeds), {
            "experiment": cfg.name, "seeds": list(seeds), "runs": [f"s{s}" for s in seeds],
            "episodes": episodes, "created": storage.now(), "command": command}
            | (extra or {}))
        group.folder.mkdir(parents=True, exist_ok=True)
        if plan_runs:
            for seed, run in zip(seeds, group.runs, strict=True):
                plan(run, group.config(seed), command)
        group._write()
        return group

    @classmethod
    def reopen(cls, folder: Path, cfg: ExperimentConfig, seeds: list[int]) -> SeedGroup:
        """The group in ``folder``, to continue training ``cfg`` over ``seeds`` (a
        ``CheckpointError`` if its ``group.json`` is unreadable or names other seeds);
        ``status: running`` again until it finishes."""
        manifest, _ = group_runs(folder)
        if manifest.get("seeds") != list(seeds) or manifest.get("experiment") != cfg.name:
            raise CheckpointError(f"{folder}: holds another seed group")
        group = cls(Path(folder), cfg, list(seeds), manifest)
        group.manifest.update(RUNNING, updated=storage.now())
        group._write()
        return group

    @classmethod
    def shared(cls, folder: Path, cfg: ExperimentConfig, seeds: list[int], episodes: int,
               command: str) -> SeedGroup:
        """The group in ``folder`` shared by the workers of a distributed study: under the
        group lock, ``group.json`` is written if missing (a ``CheckpointError`` if it names
        other seeds) and every seed without a folder is created at episode 0 (status
        ``created``), so every seed is resumable and ``forcerl evaluate GROUP`` finds each
        one however the study stops.  Each worker calls it before it takes a cell."""
        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        with group_lock(folder):
            if is_group(folder):
                manifest, _ = group_runs(folder)
                if manifest.get("seeds") != list(seeds) or \
                        manifest.get("experiment") != cfg.name:
                    raise CheckpointError(f"{folder}: holds another seed group")
                group = cls(folder, cfg, list(seeds), manifest)
            else:
                group = cls.create(folder.parent, cfg, seeds, episodes, command,
                                   folder=folder, extra=RUNNING)
            for seed, run in zip(seeds, group.runs, strict=True):
                if not run.exists() and not run.is_symlink():
                    seed_state(run, group.config(seed), command)
        return group

    def refresh(self, command: str, stopped: bool = False) -> None:
        """Rewrite ``group.json`` under the group lock from every seed's folder (its status
        and ``episodes_done``, ``seed_state``): what a distributed study's worker does after
        each cell; ``stopped`` records the group as interrupted."""
        with group_lock(self.folder):
            with contextlib.suppress(CheckpointError):  # another worker's latest manifest
                self.manifest = group_runs(self.folder)[0]
            self.finish([seed_state(d, self.config(s), command)
                         for s, d in zip(self.seeds, self.runs, strict=True)], stopped)
            if not stopped and self.manifest["status"] != RunStatus.COMPLETED:
                self.manifest.update(RUNNING)  # other cells are still waiting or training
                self._write()

    @property
    def runs(self) -> list[Path]:
        """The run folders, in seed order."""
        return [self.folder / f"s{s}" for s in self.seeds]

    def config(self, seed: int) -> ExperimentConfig:
        return dataclasses.replace(self.cfg, seed=seed)

    def finish(self, summaries: list[dict[str, Any]], stopped: bool = False) -> None:
        """Record the group's status and each seed's real ``episodes_done`` and status."""
        status = RunStatus.of_all(x["status"] for x in summaries)
        self.manifest.update(
            status=RunStatus.INTERRUPTED.value if stopped else status.value,
            episodes_done={f"s{x['seed']}": x["episodes_done"] for x in summaries},
            run_status={f"s{x['seed']}": str(x["status"]) for x in summaries},
            updated=storage.now())
        self._write()

    def stopped(self, summaries: dict[int, dict[str, Any]], command: str) -> list[dict[str, Any]]:
        """Finish a stopped group: every seed without a summary gets its state from its
        folder (``seed_state``: a seed that never began is created at episode 0), then
        ``finish``; the summaries in seed order."""
        out = [summaries.get(s) or seed_state(d, self.config(s), command)
               for s, d in zip(self.seeds, self.runs, strict=True)]
        self.finish(out, stopped=True)
        return out

    def _write(self) -> None:
        storage.write_text_atomic(self.folder / GROUP_FILE,
                                  json.dumps(self.manifest, indent=2) + "\n")


def _train_one(raw: dict[str, Any], run_dir: str, episodes: int, outputs: OutputOptions,
               command: str) -> dict[str, Any] | None:
    """Worker: train one seed into ``run_dir`` (top level, so a process pool can pickle it);
    with ``outputs.trace`` the run writes its ``train.mcap`` as a single run does.  None
    when the group was stopped before this seed began.
    """
    from forcerl_cli.learners.select import is_tabular, learner_for
    from forcerl_cli.runs import workers
    from forcerl_cli.runs.training import StepSink, create_whole, train_run

    if workers.stop_requested():  # stopped, or the leader is gone: no folder for this seed
        return None
    cfg = ExperimentConfig.from_mapping(raw, source=f"{run_dir}/config.yaml")
    with workers.busy():
        learner = learner_for(cfg)
        with create_whole(Path(run_dir), cfg, command=command, learner=learner) as run:
            hooks = []
            if outputs.trace and is_tabular(cfg):  # the table's step log feeds the trace
                from forcerl_cli.io.trace_sinks import McapSink

                hooks.append(StepSink(McapSink(run.path, cfg, 0, episodes,
                                               outputs.trace_episodes, command=command)))
            return train_run(run, learner, episodes, hooks,
                             should_stop=workers.stop_requested).to_json()


def seed_state(run_dir: Path, cfg: ExperimentConfig, command: str) -> dict[str, Any]:
    """A seed's summary from its run folder (its worker was stopped before it reported);
    a seed that never started is created now (episode 0, status ``created``), so it is
    resumable and ``forcerl evaluate GROUP`` finds every seed."""
    from forcerl_cli.errors import ForcerlError
    from forcerl_cli.learners.select import learner_for
    from forcerl_cli.runs.training import create_whole

    if not (run_dir / storage.RUN_FILE).exists():
        with create_whole(run_dir, cfg, command=command, learner=learner_for(cfg)) as run:
            info = run.info
    else:
        try:
            info = storage.read_run_json(run_dir)
        except ForcerlError:
            info = {}
    return {"run_dir": str(run_dir), "experiment": cfg.name, "seed": cfg.seed,
            "status": RunStatus.parse(info.get("status", RunStatus.CREATED)).value,
            "episodes_done": int(info.get("episodes_done", 0)),
            "train_seconds": float(info.get("train_seconds", 0.0)),
            "substeps": int(info.get("substeps", 0)), "ns_per_substep": None,
            "training_success_last_100": None, "final_filtered_reward": None}


def train_group(cfg: ExperimentConfig, seeds: list[int], runs_dir: Path, episodes: int,
                command: str, workers: int | None = None, outputs: OutputOptions = NO_OUTPUTS
                ) -> tuple[Path, list[dict[str, Any]]]:
    """Train one run per seed in a process pool (default: one worker per core, no more
    than seeds).  Returns the group folder and the run summaries in seed order.  With
    ``outputs.trace`` every run writes ``train.mcap`` (``trace_sinks.McapSink``); Rerun
    options do not apply to a group.
    """
    from forcerl_cli.io import resources

    resources.check(resources.training_estimate(cfg, episodes), f"training {cfg.name}")
    group = SeedGroup.create(runs_dir, cfg, seeds, episodes, command, extra=RUNNING)
    jobs = [(group.config(s).to_mapping(), str(d), episodes, outputs, command)
            for s, d in zip(seeds, group.runs, strict=True)]
    results, errors, stopped = _run_pool(jobs, workers or min(len(seeds), os.cpu_count() or 1))
    summaries = [r if r is not None else seed_state(d, group.config(s), command)
                 for s, d, r in zip(seeds, group.runs, results, strict=True)]
    group.finish(summaries, stopped)
    real = [e for e in errors if not isinstance(e, KeyboardInterrupt | BrokenProcessPool)]
    if real and not stopped:
        raise real[0]
    return group.folder, summaries


def _run_pool(jobs: list[tuple[Any, ...]], n: int
              ) -> tuple[list[dict[str, Any] | None], list[BaseException], bool]:
    """``_train_one`` of every job in a pool of ``n``: the results (None for a seed that
    never ran), the workers' errors, and whether a signal stopped the group."""
    from forcerl_cli.runs import workers as wk
    from forcerl_cli.runs.signals import stop_on_sigint

    pool, stop_event = wk.pool(n)
    results: list[dict[str, Any] | None] = [None] * len(jobs)
    errors: list[BaseException] = []
    # Ctrl-C, TERM or HUP: the workers stop after their chunk and checkpoint; we wait for them
    with stop_on_sigint(lambda signum: stop_event.set()) as stop, pool:
        futures = [pool.submit(_train_one, *job) for job in jobs]
        pending = set(futures)
        while pending:
            _, pending = wait(pending, timeout=0.2, return_when=FIRST_EXCEPTION)
            if stop[0]:
                stop_event.set()
                for f in pending:
                    f.cancel()
        for i, f in enumerate(futures):
            if f.cancelled():
                continue
            try:
                results[i] = f.result()
            except BaseException as exc:  # noqa: BLE001 (its run folder says how far it got)
                errors.append(exc)
    return results, errors, stop[0]


@contextlib.contextmanager
def group_lock(folder: Path) -> Iterator[None]:
    """An exclusive ``flock`` on ``folder/.group.lock``, waited for (never through a link):
    one writer of ``group.json`` at a time among the processes that share the folder."""
    from forcerl_cli.errors import ForcerlError

    path = Path(folder) / GROUP_LOCK
    try:
        fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW, 0o600)
    except OSError as exc:
        raise ForcerlError(f"{path}: cannot open the group lock: {exc.strerror} (forcerl "
                           "opens no file of a run folder through a link)") from None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)  # releases the lock


def is_group(path: Path) -> bool:
    return (Path(path) / GROUP_FILE).is_file()


def group_runs(group: Path) -> tuple[dict[str, Any], list[Path]]:
    """group.json and its run folders, in seed order."""
    path = Path(group) / GROUP_FILE
    try:
        manifest = json.loads(path.read_text())
        runs = [Path(group) / r for r in manifest["runs"]]
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise CheckpointError(f"{path}: corrupt group file ({exc})") from None
    return manifest, runs
