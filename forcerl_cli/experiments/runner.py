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


def run_training(cfg: ExperimentConfig, run_dir: Path, agent: AgentState, n_episodes: int,
                 sinks: Sequence[Sink] = (), quiet: bool = False,
                 checkpoint_seconds: float = 10.0, label: str = "training") -> dict[str, Any]:
    """Train ``n_episodes`` more episodes into ``run_dir``; return the run summary."""
    info = storage.read_run_json(run_dir) if (run_dir / storage.RUN_FILE).exists() else {}
    info.update(forcerl_version=__version__, experiment=cfg.name, seed=cfg.seed,
                fingerprint=cfg.fingerprint(), status="running")
    info.setdefault("created", storage.now())
    train_seconds = float(info.get("train_seconds", 0.0))
    storage.write_run_json(run_dir, info | {"episodes_done": agent.episodes_done})
    pending: list[dict[str, np.ndarray]] = []
    recent_success: list[np.ndarray] = []
    status, error = "completed", None

    def checkpoint(state: str) -> None:
        for rows in pending:
            storage.append_episodes(run_dir, rows)
        pending.clear()
        storage.save_checkpoint(run_dir, cfg, agent)
        info.update(status=state, episodes_done=agent.episodes_done,
                    train_seconds=round(train_seconds, 4), substeps=agent.substeps,
                    updated=storage.now())
        storage.write_run_json(run_dir, info)

    last_save = time.monotonic()
    with stop_on_sigint() as stop, Progress(n_episodes, label, quiet=quiet) as bar:
        try:
            for chunk in train(cfg, agent, n_episodes):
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
        except SimulationError as exc:
            status, error = "failed", str(exc)
    for sink in sinks:
        sink.close(status)
    if status == "failed":
        # the Q-table of the failed chunk is garbage: keep the last checkpoint only
        info.update(status="failed", error=error, updated=storage.now())
        storage.write_run_json(run_dir, info)
        raise SimulationError(error or "simulation failed")
    checkpoint(status)
    success = np.concatenate(recent_success)[-100:] if recent_success else np.zeros(0)
    return {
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
