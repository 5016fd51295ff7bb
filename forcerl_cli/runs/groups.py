"""Seed groups: one run per training seed, trained in parallel, evaluated together.

Layout of ``runs/<experiment>/<YYYYmmdd-HHMMSS>-seeds<spec>/``:

==============  ==============================================================
group.json      experiment, seeds, the run folders (relative), command line
s<seed>/        an ordinary run folder (``storage``), resumable on its own
eval/<name>/    the group evaluation: every seed and the mean with a t-interval
==============  ==============================================================

Ctrl-C, SIGTERM or SIGHUP stops every worker (``workers``): each running seed saves its
checkpoint, seeds not yet started get their episode-0 checkpoint, and ``group.json`` records
``status: interrupted`` with each seed's real ``episodes_done``.  Every run folder is
resumable on its own.
"""

from __future__ import annotations

import dataclasses
import json
import os
from concurrent.futures import FIRST_EXCEPTION, wait
from concurrent.futures.process import BrokenProcessPool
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
        raise ConfigError(f"seeds {text!r}: must be distinct seeds >= 0 such as 0-9 or 1,4,7")
    return seeds


def _train_one(raw: dict[str, Any], run_dir: str, episodes: int, outputs: OutputOptions,
               command: str) -> dict[str, Any]:
    """Worker: train one seed into ``run_dir`` (top level, so a process pool can pickle it);
    with ``outputs.trace`` the run writes its ``train.mcap`` as a single run does.
    """
    from forcerl_cli.experiments.runner import run_training
    from forcerl_cli.io.lock import RunLock
    from forcerl_cli.rl.learning import AgentState
    from forcerl_cli.runs import workers

    if workers.stop_requested():
        return {"run_dir": run_dir, "status": "not started"}
    cfg = ExperimentConfig.from_mapping(raw, source=f"{run_dir}/config.yaml")
    tabular = cfg.learning.algorithm == "q_learning"
    with workers.busy(), RunLock(Path(run_dir), command):
        agent = AgentState.new(cfg) if tabular else None
        sinks = []
        if outputs.trace and tabular:
            from forcerl_cli.io.trace_sinks import McapSink

            sinks.append(McapSink(Path(run_dir), cfg, 0, episodes, outputs.trace_episodes,
                                  command=command))
        return run_training(cfg, Path(run_dir), agent, episodes, sinks=sinks, quiet=True,
                            should_stop=workers.stop_requested)


def _seed_state(run_dir: Path, cfg: ExperimentConfig, command: str) -> dict[str, Any]:
    """A seed's summary from its run folder (its worker was stopped before it reported);
    a seed that never started gets its episode-0 checkpoint, so it is resumable."""
    from forcerl_cli.errors import ForcerlError
    from forcerl_cli.io import storage
    from forcerl_cli.io.lock import RunLock
    from forcerl_cli.rl.learning import AgentState

    try:
        info = storage.read_run_json(run_dir)
    except ForcerlError:
        info = {}
    if cfg.learning.algorithm == "q_learning" and not (run_dir / storage.QTABLE_FILE).exists():
        with RunLock(run_dir, command):
            agent = AgentState.new(cfg)
            storage.save_checkpoint(run_dir, cfg, agent)
            info = {"experiment": cfg.name, "seed": cfg.seed, "status": "not started",
                    "episodes_done": 0, "fingerprint": cfg.fingerprint(),
                    "created": storage.now()}
            storage.write_run_json(run_dir, info)
    return {"run_dir": str(run_dir), "experiment": cfg.name, "seed": cfg.seed,
            "status": str(info.get("status", "unknown")),
            "episodes_done": int(info.get("episodes_done", 0)),
            "train_seconds": float(info.get("train_seconds", 0.0)),
            "substeps": int(info.get("substeps", 0)), "ns_per_substep": None,
            "training_success_last_100": None, "final_filtered_reward": None}


def train_group(cfg: ExperimentConfig, seeds: list[int], runs_dir: Path, episodes: int,
                workers: int | None = None, outputs: OutputOptions = NO_OUTPUTS
                ) -> tuple[Path, list[dict[str, Any]]]:
    """Train one run per seed in a process pool (default: one worker per core, no more
    than seeds).  Returns the group folder and the run summaries in seed order.  With
    ``outputs.trace`` every run writes ``train.mcap`` (``trace_sinks.McapSink``); Rerun
    options do not apply to a group.
    """
    from forcerl_cli.experiments.runner import stop_on_sigint
    from forcerl_cli.io import resources, storage
    from forcerl_cli.runs import workers as wk

    resources.check(resources.training_estimate(cfg, episodes), f"training {cfg.name}")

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
    summaries = []
    for (raw, d, *_), r in zip(jobs, results, strict=True):
        if r is None or r.get("status") == "not started":
            c = ExperimentConfig.from_mapping(raw, source=f"{d}/config.yaml")
            r = _seed_state(Path(d), c, storage.command_line())
        summaries.append(r)
    interrupted = stop[0] or any(x["status"] != "completed" for x in summaries)
    manifest.update(status="interrupted" if interrupted else "completed",
                    episodes_done={f"s{x['seed']}": x["episodes_done"] for x in summaries},
                    updated=storage.now())
    storage.write_text_atomic(group / GROUP_FILE, json.dumps(manifest, indent=2) + "\n")
    real = [e for e in errors if not isinstance(e, KeyboardInterrupt | BrokenProcessPool)]
    if real and not stop[0]:
        raise real[0]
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
