"""Seed groups: one run per training seed, trained in parallel, evaluated together.

Layout of ``runs/<experiment>/<YYYYmmdd-HHMMSS>-seeds<spec>/``:

==============  ==============================================================
group.json      experiment, seeds, the run folders (relative), command line
s<seed>/        an ordinary run folder (``storage``), resumable on its own
eval/<name>/    the group evaluation: every seed and the mean with a t-interval
==============  ==============================================================
"""

from __future__ import annotations

import dataclasses
import json
import multiprocessing
import os
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

from forcerl_cli.config import ExperimentConfig
from forcerl_cli.errors import CheckpointError, ConfigError
from forcerl_cli.io.outputs import NO_OUTPUTS, OutputOptions

GROUP_FILE = "group.json"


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
        raise ConfigError(f"--seeds {text!r}: must be distinct seeds >= 0 such as 0-9 or 1,4,7")
    return seeds


def _train_one(raw: dict[str, Any], run_dir: str, episodes: int, outputs: OutputOptions,
               command: str) -> dict[str, Any]:
    """Worker: train one seed into ``run_dir`` (top level, so a process pool can pickle it);
    with ``outputs.trace`` the run writes its ``train.mcap`` as a single run does.
    """
    from forcerl_cli.experiments.runner import run_training
    from forcerl_cli.rl.learning import AgentState

    cfg = ExperimentConfig.from_mapping(raw, source=f"{run_dir}/config.yaml")
    tabular = cfg.learning.algorithm == "q_learning"
    agent = AgentState.new(cfg) if tabular else None
    sinks = []
    if outputs.trace and tabular:
        from forcerl_cli.io.trace_sinks import McapSink

        sinks.append(McapSink(Path(run_dir), cfg, 0, episodes, outputs.trace_episodes,
                              command=command))
    return run_training(cfg, Path(run_dir), agent, episodes, sinks=sinks, quiet=True)


def train_group(cfg: ExperimentConfig, seeds: list[int], runs_dir: Path, episodes: int,
                workers: int | None = None, outputs: OutputOptions = NO_OUTPUTS
                ) -> tuple[Path, list[dict[str, Any]]]:
    """Train one run per seed in a process pool (default: one worker per core, no more
    than seeds).  Returns the group folder and the run summaries in seed order.  With
    ``outputs.trace`` every run writes ``train.mcap`` (``trace_sinks.McapSink``); Rerun
    options do not apply to a group.
    """
    from forcerl_cli.experiments.runner import stop_on_sigint
    from forcerl_cli.io import storage

    spec = f"{seeds[0]}-{seeds[-1]}" if seeds == list(range(seeds[0], seeds[-1] + 1)) else \
        "_".join(map(str, seeds))
    group = storage.new_stamped_dir(Path(runs_dir) / cfg.name, f"-seeds{spec}")
    jobs = []
    for seed in seeds:
        c = dataclasses.replace(cfg, seed=seed)
        d = group / f"s{seed}"
        d.mkdir()
        storage.write_text_atomic(d / storage.CONFIG_FILE, c.to_yaml())
        storage.write_text_atomic(d / storage.COMMAND_FILE, storage.command_line() + "\n")
        jobs.append((c.to_mapping(), str(d), episodes, outputs, storage.command_line()))
    manifest = {"experiment": cfg.name, "seeds": seeds, "runs": [f"s{s}" for s in seeds],
                "episodes": episodes, "created": storage.now(),
                "command": storage.command_line()}
    storage.write_text_atomic(group / GROUP_FILE, json.dumps(manifest, indent=2) + "\n")
    n = workers or min(len(seeds), os.cpu_count() or 1)
    ctx = multiprocessing.get_context("spawn")  # numba and fork do not mix well
    # Ctrl-C reaches the workers too; each checkpoints its run, and we wait for them
    with stop_on_sigint(), ProcessPoolExecutor(max_workers=n, mp_context=ctx) as pool:
        futures = [pool.submit(_train_one, *job) for job in jobs]
        summaries = [f.result() for f in futures]
    return group, summaries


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
