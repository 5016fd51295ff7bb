"""The one training loop, for every learner: ``train_run(run, learner, n, hooks)``.

The learner pushes chunks of episodes (``learners.base``); after each the hooks see it
(MCAP traces, Rerun, the CLI's progress bar); every ``checkpoint_seconds`` and at the end
the episode rows go to ``episodes.csv`` and the learner's files and ``run.json`` are
rewritten atomically (``runs.folder``).  Ctrl-C (SIGINT), SIGTERM and SIGHUP ask the loop
to stop after the current chunk and checkpoint there (``runs.signals``).  A failing hook
stops the loop the same way: the run saves its checkpoint first, then reports the hook's
failure (``SinkError``).  A session's trace is named in ``run.json`` (``open_trace``) until
it is closed; the next session records a trace lost to a kill in ``lost_traces``.  Every
``evaluation.eval_every`` episodes the greedy policy is evaluated into
``evaluations.csv`` (docs/evaluation.md).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from forcerl_cli import __version__
from forcerl_cli.config import ExperimentConfig
from forcerl_cli.errors import ForcerlError, SimulationError
from forcerl_cli.learners.base import Chunk, Learner
from forcerl_cli.runs.folder import RunFolder, RunStatus, observation_name
from forcerl_cli.runs.signals import stop_on_sigint
from forcerl_cli.runs.summary import RunSummary, peak_rss_mib


class Hook(Protocol):
    """Sees the training as it goes (``StepSink``, the CLI's progress bar)."""

    def chunk(self, cfg: ExperimentConfig, chunk: Chunk) -> None: ...

    def close(self, status: str) -> None: ...


class StepSink:
    """A hook around a sink of the table's step log (``trace_sinks.McapSink``,
    ``viz.RerunSink``, ``viz.RerunProcess``): ``sink.chunk(cfg, steps, state)``."""

    def __init__(self, sink: Any):
        self.sink = sink
        self.path = getattr(sink, "path", "")

    def chunk(self, cfg: ExperimentConfig, chunk: Chunk) -> None:
        if chunk.steps is not None:
            self.sink.chunk(cfg, chunk.steps, chunk.state)

    def evaluation(self, cfg: ExperimentConfig, row: dict[str, Any]) -> None:
        if hasattr(self.sink, "evaluation"):
            self.sink.evaluation(cfg, row)

    def close(self, status: str) -> None:
        self.sink.close(status)


class SinkError(ForcerlError):
    """A trace or Rerun sink failed; the run's checkpoint was saved before this is raised."""


@dataclass
class _Session:
    """The state of one ``train_run`` call."""

    run: RunFolder
    learner: Learner
    hooks: Sequence[Any]
    target: int
    every: int | None
    eval_starts: int | None
    checkpoint_seconds: float
    stop: Callable[[], bool]
    train_seconds: float = 0.0
    eval_seconds: float = 0.0
    status: RunStatus = RunStatus.COMPLETED
    sink_error: str | None = None
    greedy: dict[str, Any] | None = None
    recent: np.ndarray = field(default_factory=lambda: np.zeros(0))
    last_save: float = field(default_factory=time.monotonic)
    next_at: int | None = None

    def take(self, chunk: Chunk) -> bool:
        """One chunk: rows, hooks, evaluation, stop, checkpoint; False ends the training."""
        cfg, done = self.run.cfg, self.learner.episodes_done
        self.train_seconds += chunk.seconds
        if chunk.n:
            self.run.add_episodes(chunk.episodes)
            self.recent = np.concatenate([self.recent, chunk.episodes["success"]])[-100:]
            for hook in self.hooks:
                try:
                    hook.chunk(cfg, chunk)
                except Exception as exc:  # noqa: BLE001 (reported after the save)
                    self.sink_error = _sink_message(hook, exc)
        if self.next_at is not None and done >= min(self.next_at, self.target):
            self.evaluate()
        if self.stop() or self.sink_error:
            self.status = RunStatus.INTERRUPTED
            return False
        if time.monotonic() - self.last_save > self.checkpoint_seconds:
            self.checkpoint(RunStatus.RUNNING)
            self.last_save = time.monotonic()
        return done < self.target

    def evaluate(self) -> None:
        from forcerl_cli.evaluation.during_training import next_eval, point

        t0 = time.perf_counter()
        k, n = self.learner.greedy_successes(self.eval_starts)
        row = point(self.learner.episodes_done, self.learner.env_steps,
                    self.train_seconds + self.eval_seconds, k, n)
        self.eval_seconds += time.perf_counter() - t0
        self.run.add_evaluation(row)
        self.greedy = row
        self.learner.note_evaluation(row)
        for hook in self.hooks:
            if hasattr(hook, "evaluation"):
                hook.evaluation(self.run.cfg, row)
        self.next_at = next_eval(self.learner.episodes_done, self.every)

    def checkpoint(self, status: RunStatus) -> None:
        try:
            self.run.checkpoint(self.learner, status, episodes_budget=self.target,
                                train_seconds=round(self.train_seconds, 4),
                                eval_seconds=round(self.eval_seconds, 4))
        except ForcerlError:
            self.close_hooks(RunStatus.FAILED, quiet=True)
            raise

    def close_hooks(self, status: RunStatus, quiet: bool = False) -> None:
        for hook in self.hooks:
            try:
                hook.close(status.value)
            except Exception as exc:  # noqa: BLE001
                if not quiet:
                    self.sink_error = self.sink_error or _sink_message(hook, exc)

    def summary(self) -> RunSummary:
        s, learner, cfg = self, self.learner, self.run.cfg
        return RunSummary.of_greedy(
            s.greedy, peak_rss_mib=peak_rss_mib(), eval_seconds=round(s.eval_seconds, 4),
            env_steps=learner.env_steps, run_dir=str(s.run.path), experiment=cfg.name,
            algorithm=cfg.learning.algorithm, status=s.status.value,
            episodes_done=learner.episodes_done, seed=cfg.seed,
            train_seconds=round(s.train_seconds, 4), substeps=learner.substeps,
            ns_per_substep=round(1e9 * s.train_seconds / max(learner.substeps, 1), 1),
            training_success_last_100=float(s.recent.mean()) if len(s.recent) else None,
            final_filtered_reward=learner.filtered[0])


def _note_lost_trace(run: RunFolder) -> None:
    """A previous session killed before closing its trace: say so in run.json."""
    info = run.info
    open_trace = info.pop("open_trace", None)
    if not isinstance(open_trace, dict) or (run.path / str(open_trace.get("file", ""))).exists():
        return
    info.setdefault("lost_traces", []).append({
        "file": open_trace.get("file"), "first_episode": open_trace.get("first_episode"),
        "last_checkpointed_episode": info.get("episodes_done"),
        "reason": (f"the session failed ({info.get('error')}) before its trace was closed"
                   if RunStatus.parse(info.get("status")) == RunStatus.FAILED else
                   "the session was killed before its trace was closed") +
                  "; its checkpointed episodes are in episodes.csv and the checkpoint, their "
                  "trace is lost"})


def _begin(s: _Session) -> list[str]:
    """run.json says running (and names this session's trace); the names of the traces."""
    run, cfg = s.run, s.run.cfg
    _note_lost_trace(run)
    s.train_seconds = float(run.info.get("train_seconds", 0.0))
    s.eval_seconds = float(run.info.get("eval_seconds", 0.0))
    run.set_status(RunStatus.RUNNING)
    run.info.update(forcerl_version=__version__, experiment=cfg.name, seed=cfg.seed,
                    fingerprint=cfg.fingerprint(), algorithm=cfg.learning.algorithm,
                    observation=observation_name(cfg))
    run.info.pop("error", None)
    traces = [str(p.name) for h in s.hooks if str(p := getattr(h, "path", "")).endswith(".mcap")]
    if traces:
        run.info["open_trace"] = {"file": traces[0],
                                  "first_episode": s.learner.episodes_done + 1}
    return traces


def train_run(run: RunFolder, learner: Learner, n: int, hooks: Sequence[Any] = (), *,
              checkpoint_seconds: float = 10.0, should_stop: Callable[[], bool] | None = None,
              eval_every: int | None = None, eval_starts: int | None = None) -> RunSummary:
    """Train ``n`` more episodes of ``learner`` into ``run`` (open, so its lock is held).

    ``should_stop`` (polled between chunks, like the signal flag) lets a seed group's
    leader stop its workers.  Every ``eval_every`` episodes (default
    ``evaluation.eval_every``) the greedy policy is evaluated on ``eval_starts`` starts.
    """
    from forcerl_cli.evaluation.during_training import eval_interval, next_eval

    every = eval_interval(run.cfg, eval_every)
    with stop_on_sigint() as flag:
        s = _Session(run, learner, hooks, learner.episodes_done + n, every, eval_starts,
                     checkpoint_seconds, lambda: flag[0] or bool(should_stop and should_stop()),
                     next_at=next_eval(learner.episodes_done, every))
        traces = _begin(s)
        learner.start(run.path)
        if learner.episodes_done == 0:  # a run killed from here on is resumable
            s.checkpoint(RunStatus.RUNNING)
        else:  # its files are the checkpoint it continues from
            run.write_info(episodes_done=learner.episodes_done)
        try:
            learner.train(n, s.take, every)
        except SimulationError as exc:
            s.close_hooks(RunStatus.FAILED, quiet=True)
            # the learner's state after the failed chunk is garbage: keep the last checkpoint
            run.fail(str(exc))
            raise
    if s.status == RunStatus.COMPLETED and learner.episodes_done < s.target:
        s.status = RunStatus.INTERRUPTED  # the learner stopped short (SB3's step bound)
    s.checkpoint(s.status)  # saved before any hook may fail while closing
    s.close_hooks(s.status)
    if traces and not s.sink_error:
        run.info.pop("open_trace", None)
    run.write_info(**({"error": s.sink_error} if s.sink_error else {}))
    if s.sink_error:
        raise SinkError(f"{s.sink_error}; the checkpoint was saved at episode "
                        f"{learner.episodes_done}, continue with: forcerl resume {run.path}")
    return s.summary()


def create_whole(folder: Path, cfg: ExperimentConfig, *, command: str,
                 learner: Learner) -> RunFolder:
    """A new run in ``folder`` (``RunFolder.create_at``; a seed of a group, a study cell)
    that appears whole: a missing folder is filled under a hidden temporary name beside it
    and then renamed, so a kill at any moment leaves no folder or one with its episode-0
    checkpoint and a status.  A folder that appeared meanwhile is refused, never reused."""
    import errno
    import shutil

    from forcerl_cli.io import storage

    folder = Path(folder)
    if folder.exists() or folder.is_symlink():
        return RunFolder.create_at(folder, cfg, command=command, learner=learner)
    tmp = storage.new_temp_dir(folder.parent)
    try:
        run = RunFolder.create_at(tmp, cfg, command=command, learner=learner)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    try:  # atomic; refused if another writer made the folder meanwhile
        tmp.rename(folder)
    except BaseException as exc:
        run.close()
        shutil.rmtree(tmp, ignore_errors=True)
        if isinstance(exc, OSError) and exc.errno in (errno.EEXIST, errno.ENOTEMPTY):
            raise storage.CheckpointError(
                f"{folder}: already exists; a new run never reuses a folder") from None
        if isinstance(exc, OSError):
            raise storage.os_error(folder, exc, "cannot create the folder") from None
        raise
    run.path = folder  # the lock is held on the open file, which moved with the folder
    return run


def train_new(folder: Path, cfg: ExperimentConfig, n: int, hooks: Sequence[Any] = (), *,
              learner: Learner | None = None, command: str = "", **options: Any
              ) -> RunSummary:
    """A new run in ``folder`` (``create_whole``: a seed of a group, a study cell)
    trained for ``n`` episodes by ``learner`` (default: a new one for ``cfg``)."""
    from forcerl_cli.learners.select import learner_for

    learner = learner if learner is not None else learner_for(cfg)
    with create_whole(folder, cfg, command=command, learner=learner) as run:
        return train_run(run, learner, n, hooks, **options)


def _sink_message(hook: Any, exc: Exception) -> str:
    sink = getattr(hook, "sink", hook)
    what = type(sink).__name__
    if isinstance(exc, OSError):
        where = exc.filename or getattr(sink, "path", "")
        return f"{what} failed: {where}: {exc.strerror or exc}"
    return f"{what} failed: {str(exc).splitlines()[0] if str(exc) else type(exc).__name__}"
