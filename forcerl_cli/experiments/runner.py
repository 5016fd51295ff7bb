"""Training runs: the loop that ties learning, storage, progress and trace sinks together.

``run_training`` drives ``learning.train`` chunk by chunk.  After each chunk the sinks see
it (MCAP traces, Rerun); every ``checkpoint_seconds`` and at the end the episode rows are
appended to ``episodes.csv`` and ``qtable.npz`` and ``run.json`` are rewritten atomically.
Ctrl-C (SIGINT), SIGTERM and SIGHUP ask the loop to stop after the current chunk and
checkpoint there.  A checkpoint is written before the first episode too, so a run killed at
any moment is resumable.  A failing sink (trace, Rerun) stops the loop the same way: the run
saves its checkpoint first, then reports the sink's failure (``SinkError``).  A session's
trace is named in ``run.json`` (``open_trace``) until it is closed; the next session records
a trace lost to a kill in ``lost_traces``.
"""

from __future__ import annotations

import contextlib
import signal
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from forcerl_cli import __version__
from forcerl_cli.config import ExperimentConfig
from forcerl_cli.errors import ForcerlError, SimulationError, StorageError
from forcerl_cli.io import storage
from forcerl_cli.rl.learning import AgentState, TrainingChunk, train
from forcerl_cli.viz.progress import Progress


class Sink(Protocol):
    """Consumes training chunks (``trace_sinks.McapSink``, ``viz.RerunSink``)."""

    def chunk(self, cfg: ExperimentConfig, chunk: TrainingChunk, agent: AgentState) -> None: ...

    def close(self, status: str) -> None: ...


STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)
_ACTIVE: list[list[bool]] = []  # the flags of the enclosing stop_on_sigint blocks


class SinkError(ForcerlError):
    """A trace or Rerun sink failed; the run's checkpoint was saved before this is raised."""


@contextlib.contextmanager
def stop_on_sigint(on_stop: Callable[[int], None] | None = None) -> Iterator[list[bool]]:
    """Turn Ctrl-C, SIGTERM and SIGHUP into a flag checked between chunks (so state is never
    half-updated); ``on_stop(signum)`` is called at the first one (a group stops its
    workers there).

    Nested uses share the outcome: an inner block starts stopped if a signal reached the
    outer one (a command installs it before taking the run lock and compiling, so a TERM
    during start-up still ends in a saved, interrupted run), and hands a stop back out.
    """
    outer = _ACTIVE[-1] if _ACTIVE else None
    flag = [bool(outer and outer[0])]

    def handler(signum: int, frame: object) -> None:
        if flag[0] and signum == signal.SIGINT:  # a second Ctrl-C while stopping: stop now
            raise KeyboardInterrupt
        first = not flag[0]
        flag[0] = True
        if first and on_stop is not None:
            on_stop(signum)

    previous = {}
    try:
        for sig in STOP_SIGNALS:
            previous[sig] = signal.signal(sig, handler)
    except ValueError:  # not in the main thread
        yield flag
        return
    _ACTIVE.append(flag)
    try:
        yield flag
    finally:
        _ACTIVE.pop()
        for sig, old in previous.items():
            signal.signal(sig, old)
        if outer is not None and flag[0]:
            outer[0] = True


def _note_lost_trace(run_dir: Path, info: dict[str, Any]) -> None:
    """A previous session killed before closing its trace: say so in run.json."""
    open_trace = info.pop("open_trace", None)
    if not isinstance(open_trace, dict) or (run_dir / str(open_trace.get("file", ""))).exists():
        return
    first = open_trace.get("first_episode")
    info.setdefault("lost_traces", []).append({
        "file": open_trace.get("file"), "first_episode": first,
        "last_checkpointed_episode": info.get("episodes_done"),
        "reason": "the session was killed before its trace was closed; its episodes are in "
                  "episodes.csv and the checkpoint, their trace is lost"})


def run_training(cfg: ExperimentConfig, run_dir: Path, agent: AgentState | None,
                 n_episodes: int, sinks: Sequence[Sink] = (), quiet: bool = False,
                 checkpoint_seconds: float = 10.0, label: str = "training",
                 should_stop: Callable[[], bool] | None = None,
                 eval_every: int | None = None, eval_starts: int | None = None
                 ) -> dict[str, Any]:
    """Train ``n_episodes`` more episodes into ``run_dir``; return the run summary.

    ``should_stop`` (polled between chunks, like the signal flag) lets a seed group's
    leader stop its workers.  The caller holds the run's lock (``io.lock.RunLock``).
    Every ``eval_every`` episodes (default ``evaluation.eval_every``) the greedy policy is
    evaluated on ``eval_starts`` starts into ``evaluations.csv``, and once more at the end.
    An SB3 learner (``learning.algorithm``) trains in ``sb3_runner`` (``agent`` unused).
    """
    if cfg.learning.algorithm != "q_learning":
        from forcerl_cli.experiments.sb3_runner import run_sb3_training

        return run_sb3_training(cfg, run_dir, n_episodes, sinks=sinks, quiet=quiet,
                                checkpoint_seconds=checkpoint_seconds, label=label,
                                eval_every=eval_every, eval_starts=eval_starts,
                                should_stop=should_stop)
    assert agent is not None
    from forcerl_cli.evaluation.during_training import TableProbe, eval_interval, next_eval
    from forcerl_cli.runs.evaluations import append_evaluations

    every = eval_interval(cfg, eval_every)
    probe: TableProbe | None = None  # built at the first evaluation, inside the signal guard
    eval_rows: list[dict[str, Any]] = []
    info = storage.read_run_json(run_dir) if (run_dir / storage.RUN_FILE).exists() else {}
    _note_lost_trace(run_dir, info)
    info.update(forcerl_version=__version__, experiment=cfg.name, seed=cfg.seed,
                fingerprint=cfg.fingerprint(), status="running")
    info.pop("error", None)
    info.setdefault("created", storage.now())
    traces = [str(p.name) for s in sinks if str(p := getattr(s, "path", "")).endswith(".mcap")]
    if traces:
        info["open_trace"] = {"file": traces[0], "first_episode": agent.episodes_done + 1}
    train_seconds = float(info.get("train_seconds", 0.0))
    eval_seconds = float(info.get("eval_seconds", 0.0))
    pending: list[dict[str, np.ndarray]] = []
    recent_success: list[np.ndarray] = []
    status, error, sink_error = "completed", None, None

    def checkpoint(state: str) -> None:
        try:
            for rows in pending:
                storage.append_episodes(run_dir, rows)
            pending.clear()
            append_evaluations(run_dir, eval_rows)
            eval_rows.clear()
            storage.save_checkpoint(run_dir, cfg, agent)
            info.update(status=state, episodes_done=agent.episodes_done,
                        train_seconds=round(train_seconds, 4), substeps=agent.substeps,
                        eval_seconds=round(eval_seconds, 4), updated=storage.now())
            storage.write_run_json(run_dir, info)
        except StorageError as exc:  # the previous checkpoint stands (atomic writes)
            info.update(status="failed", error=str(exc), updated=storage.now())
            with contextlib.suppress(ForcerlError):
                storage.write_run_json(run_dir, info)
            for sink in sinks:
                with contextlib.suppress(Exception):
                    sink.close("failed")
            raise

    if not (run_dir / storage.QTABLE_FILE).exists() or agent.episodes_done == 0:
        checkpoint("running")  # episode 0: a run killed from here on is resumable
    else:
        storage.write_run_json(run_dir, info | {"episodes_done": agent.episodes_done})
    last_save = time.monotonic()
    greedy: dict[str, Any] | None = None
    with stop_on_sigint() as stop, Progress(n_episodes, label, quiet=quiet) as bar:
        try:
            target = agent.episodes_done + n_episodes
            while agent.episodes_done < target and status == "completed":
                at = next_eval(agent.episodes_done, every)  # train up to the next evaluation
                end = target if at is None else min(target, at)
                for chunk in train(cfg, agent, end - agent.episodes_done):
                    train_seconds += chunk.seconds
                    pending.append(chunk.episodes)
                    recent_success[:] = [np.concatenate(
                        [*recent_success, chunk.episodes["success"]])[-100:]]  # bounded
                    for sink in sinks:
                        try:
                            sink.chunk(cfg, chunk, agent)
                        except Exception as exc:  # noqa: BLE001 (reported after the save)
                            sink_error = _sink_message(sink, exc)
                    with contextlib.suppress(OSError):  # a closed terminal (SIGHUP)
                        bar.advance(chunk.n)
                    if stop[0] or sink_error or (should_stop is not None and should_stop()):
                        status = "interrupted"
                        break
                    if time.monotonic() - last_save > checkpoint_seconds:
                        checkpoint("running")
                        last_save = time.monotonic()
                if every is not None and agent.episodes_done in (at, target):
                    t0 = time.perf_counter()
                    probe = probe or TableProbe(cfg, eval_starts)
                    row = evaluation_point(cfg, probe, agent, train_seconds + eval_seconds)
                    eval_seconds += time.perf_counter() - t0
                    eval_rows.append(row)
                    greedy = row
                    for sink in sinks:
                        if hasattr(sink, "evaluation"):
                            sink.evaluation(cfg, row)
        except SimulationError as exc:
            status, error = "failed", str(exc)
    if status == "failed":
        for sink in sinks:
            with contextlib.suppress(Exception):
                sink.close(status)
        # the Q-table of the failed chunk is garbage: keep the last checkpoint only
        info.update(status="failed", error=error, updated=storage.now())
        storage.write_run_json(run_dir, info)
        raise SimulationError(error or "simulation failed")
    checkpoint(status)  # saved before any sink may fail while closing
    for sink in sinks:
        try:
            sink.close(status)
        except Exception as exc:  # noqa: BLE001
            sink_error = sink_error or _sink_message(sink, exc)
    if traces and not sink_error:
        info.pop("open_trace", None)
    if sink_error:
        info.update(error=sink_error)
    storage.write_run_json(run_dir, info)
    if sink_error:
        raise SinkError(f"{sink_error}; the checkpoint was saved at episode "
                        f"{agent.episodes_done}, continue with: forcerl resume {run_dir}")
    success = np.concatenate(recent_success)[-100:] if recent_success else np.zeros(0)
    return greedy_summary(greedy) | {
        "peak_rss_mib": peak_rss_mib(),
        "eval_seconds": round(eval_seconds, 4),
        "env_steps": agent.substeps // cfg.simulation.substeps_per_step,
        "run_dir": str(run_dir),
        "experiment": cfg.name,
        "status": status,
        "episodes_done": agent.episodes_done,
        "seed": cfg.seed,
        "train_seconds": round(train_seconds, 4),
        "substeps": agent.substeps,
        "ns_per_substep": round(1e9 * train_seconds / max(agent.substeps, 1), 1),
        "training_success_last_100": float(success.mean()) if len(success) else None,
        "final_filtered_reward": agent.filtered,
    }


def _sink_message(sink: Any, exc: Exception) -> str:
    what = type(sink).__name__
    if isinstance(exc, OSError):
        where = exc.filename or getattr(sink, "path", "")
        return f"{what} failed: {where}: {exc.strerror or exc}"
    return f"{what} failed: {str(exc).splitlines()[0] if str(exc) else type(exc).__name__}"


def evaluation_point(cfg: ExperimentConfig, probe: Any, agent: AgentState,
                     wall_seconds: float) -> dict[str, Any]:
    """The ``evaluations.csv`` row of the table's greedy policy now."""
    from forcerl_cli.evaluation.during_training import point

    return point(agent.episodes_done, agent.substeps // cfg.simulation.substeps_per_step,
                 wall_seconds, probe.successes(agent.guide), len(probe.starts))


def greedy_summary(row: dict[str, Any] | None) -> dict[str, Any]:
    """The summary keys of the last greedy evaluation (None when evaluation is off)."""
    if row is None:
        return {"greedy_success": None, "greedy_success_ci95": None, "greedy_n_starts": None}
    return {"greedy_success": row["success_rate"],
            "greedy_success_ci95": [row["ci_low"], row["ci_high"]],
            "greedy_n_starts": row["n_starts"]}


def load_for_resume(run_dir: Path) -> tuple[ExperimentConfig, AgentState | None, int]:
    """The config, the table agent (None for an SB3 run) and the episodes done of a run."""
    from forcerl_cli.learners.sb3_files import is_sb3_run

    if not is_sb3_run(run_dir):
        cfg, agent = storage.load_run_or_new(run_dir)
        return cfg, agent, agent.episodes_done
    from forcerl_cli.learners.sb3_files import load_sb3_run

    cfg, info = load_sb3_run(run_dir)
    return cfg, None, int(info.get("episodes_done", 0))


def peak_rss_mib() -> float | None:
    """Peak resident memory of this process so far [MiB] (None where not measurable)."""
    try:
        import resource
    except ImportError:
        return None
    import sys

    kib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return round(kib / (1024 * 1024 if sys.platform == "darwin" else 1024), 1)
