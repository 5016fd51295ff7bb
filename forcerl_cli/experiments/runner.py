"""Training runs: the loop that ties learning, storage, progress and trace sinks together.

``run_training`` drives ``learning.train`` chunk by chunk.  After each chunk the sinks see
it (MCAP traces, Rerun); every ``checkpoint_seconds`` and at the end the episode rows are
appended to ``episodes.csv`` and ``qtable.npz`` and ``run.json`` are rewritten atomically.
Ctrl-C (SIGINT) asks the loop to stop after the current chunk and checkpoint there.
"""

from __future__ import annotations

import contextlib
import signal
import time
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from forcerl_cli import __version__
from forcerl_cli.config import ExperimentConfig
from forcerl_cli.errors import SimulationError
from forcerl_cli.io import storage
from forcerl_cli.rl.learning import AgentState, TrainingChunk, train
from forcerl_cli.viz.progress import Progress


class Sink(Protocol):
    """Consumes training chunks (``trace_sinks.McapSink``, ``viz.RerunSink``)."""

    def chunk(self, cfg: ExperimentConfig, chunk: TrainingChunk, agent: AgentState) -> None: ...

    def close(self, status: str) -> None: ...


@contextlib.contextmanager
def stop_on_sigint() -> Iterator[list[bool]]:
    """Turn Ctrl-C into a flag checked between chunks (so state is never half-updated)."""
    flag = [False]

    def handler(signum: int, frame: object) -> None:
        if flag[0]:  # a second Ctrl-C while stopping: stop now
            raise KeyboardInterrupt
        flag[0] = True

    try:
        previous = signal.signal(signal.SIGINT, handler)
    except ValueError:  # not in the main thread
        yield flag
        return
    try:
        yield flag
    finally:
        signal.signal(signal.SIGINT, previous)


def run_training(cfg: ExperimentConfig, run_dir: Path, agent: AgentState | None,
                 n_episodes: int, sinks: Sequence[Sink] = (), quiet: bool = False,
                 checkpoint_seconds: float = 10.0, label: str = "training",
                 eval_every: int | None = None, eval_starts: int | None = None
                 ) -> dict[str, Any]:
    """Train ``n_episodes`` more episodes into ``run_dir``; return the run summary.

    Every ``eval_every`` episodes (default ``evaluation.eval_every``) the greedy policy is
    evaluated on ``eval_starts`` starts into ``evaluations.csv``, and once more at the end.
    An SB3 learner (``learning.algorithm``) trains in ``sb3_runner`` (``agent`` unused).
    """
    if cfg.learning.algorithm != "q_learning":
        from forcerl_cli.experiments.sb3_runner import run_sb3_training

        return run_sb3_training(cfg, run_dir, n_episodes, sinks=sinks, quiet=quiet,
                                checkpoint_seconds=checkpoint_seconds, label=label,
                                eval_every=eval_every, eval_starts=eval_starts)
    assert agent is not None
    from forcerl_cli.evaluation.during_training import TableProbe, eval_interval, next_eval
    from forcerl_cli.io.evaluations import append_evaluations

    every = eval_interval(cfg, eval_every)
    probe = TableProbe(cfg, eval_starts) if every is not None else None
    eval_rows: list[dict[str, Any]] = []
    info = storage.read_run_json(run_dir) if (run_dir / storage.RUN_FILE).exists() else {}
    info.update(forcerl_version=__version__, experiment=cfg.name, seed=cfg.seed,
                fingerprint=cfg.fingerprint(), status="running")
    info.setdefault("created", storage.now())
    train_seconds = float(info.get("train_seconds", 0.0))
    eval_seconds = float(info.get("eval_seconds", 0.0))
    storage.write_run_json(run_dir, info | {"episodes_done": agent.episodes_done})
    pending: list[dict[str, np.ndarray]] = []
    recent_success: list[np.ndarray] = []
    status, error = "completed", None

    def checkpoint(state: str) -> None:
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

    last_save = time.monotonic()
    with stop_on_sigint() as stop, Progress(n_episodes, label, quiet=quiet) as bar:
        try:
            target = agent.episodes_done + n_episodes
            while agent.episodes_done < target and status == "completed":
                at = next_eval(agent.episodes_done, every)
                end = target if at is None else min(target, at)
                for chunk in train(cfg, agent, end - agent.episodes_done):
                    train_seconds += chunk.seconds
                    pending.append(chunk.episodes)
                    recent_success.append(chunk.episodes["success"])
                    for sink in sinks:
                        sink.chunk(cfg, chunk, agent)
                    bar.advance(chunk.n)
                    if stop[0]:
                        status = "interrupted"
                        break
                    if time.monotonic() - last_save > checkpoint_seconds:
                        checkpoint("running")
                        last_save = time.monotonic()
                if probe is not None and (agent.episodes_done == at
                                          or agent.episodes_done == target):
                    t0 = time.perf_counter()
                    row = evaluation_point(cfg, probe, agent, train_seconds + eval_seconds)
                    eval_seconds += time.perf_counter() - t0
                    eval_rows.append(row)
                    for sink in sinks:
                        if hasattr(sink, "evaluation"):
                            sink.evaluation(cfg, row)
        except SimulationError as exc:
            status, error = "failed", str(exc)
    for sink in sinks:
        sink.close(status)
    if status == "failed":
        # the Q-table of the failed chunk is garbage: keep the last checkpoint only
        info.update(status="failed", error=error, updated=storage.now())
        storage.write_run_json(run_dir, info)
        raise SimulationError(error or "simulation failed")
    greedy = eval_rows[-1] if eval_rows else None
    checkpoint(status)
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
    from forcerl_cli.io.sb3_files import is_sb3_run

    if not is_sb3_run(run_dir):
        cfg, agent, _ = storage.load_run(run_dir)
        return cfg, agent, agent.episodes_done
    from forcerl_cli.io.sb3_files import load_sb3_run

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
