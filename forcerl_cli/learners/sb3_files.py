"""SB3 model files in a run folder: ``model.zip`` and DQN's ``replay_buffer.pkl``.

Both hold pickles (SB3's zip stores cloudpickled schedules and spaces; the replay buffer is
a pickle), and unpickling runs code from the file.  forcerl loads them only from a run
folder whose ``run.json`` names the SB3 algorithm of ``config.yaml`` and records the
SHA-256 of each file as forcerl wrote it; ``load_sb3_run`` checks both before anything is
unpickled.  Do not resume or evaluate run folders from untrusted sources.
"""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Any

from forcerl_cli.config import ExperimentConfig, load_experiment
from forcerl_cli.errors import CheckpointError, ConfigError
from forcerl_cli.io import storage

MODEL_FILE = "model.zip"
REPLAY_FILE = "replay_buffer.pkl"


def sb3_module() -> Any:
    """``stable_baselines3`` with torch set to one thread, or the one-line install hint."""
    from forcerl_cli.sb3_params import algorithm_class

    algorithm_class("dqn")  # raises the ConfigError with the install hint if missing
    import stable_baselines3
    import torch

    torch.set_num_threads(1)
    return stable_baselines3


def is_sb3_run(run_dir: Path) -> bool:
    """A run folder of an SB3 learner (a model file and no Q-table)."""
    run_dir = Path(run_dir)
    return (run_dir / MODEL_FILE).exists() and not (run_dir / storage.QTABLE_FILE).exists()


def sha256(path: Path) -> str:
    h = hashlib.sha256()
    with path.open("rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def load_sb3_run(run_dir: Path) -> tuple[ExperimentConfig, dict[str, Any]]:
    """The config and run.json of an SB3 run folder, checked before any unpickling."""
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise CheckpointError(f"{run_dir}: no such run folder")
    info = storage.read_run_json(run_dir)
    try:
        cfg = load_experiment(run_dir / storage.CONFIG_FILE)
    except ConfigError as exc:
        raise CheckpointError(f"{run_dir / storage.CONFIG_FILE}: invalid: {exc.problems[0]}"
                              ) from None
    from forcerl_cli.sb3_params import ALGORITHMS

    algo = cfg.learning.algorithm
    if info.get("algorithm") != algo or algo not in ALGORITHMS:
        raise CheckpointError(f"{run_dir}: run.json names algorithm "
                              f"{info.get('algorithm')!r}, config.yaml {algo!r}; not an SB3 "
                              "run written by forcerl")
    for name, key in ((MODEL_FILE, "model_sha256"), (REPLAY_FILE, "replay_sha256")):
        path = run_dir / name
        want = info.get(key)
        if want is None:
            if name == MODEL_FILE:
                raise CheckpointError(f"{run_dir}: run.json records no {name}; refusing to "
                                      "load a pickle forcerl did not write")
            continue
        if not path.exists():
            raise CheckpointError(f"{path}: missing (run.json records one)")
        if sha256(path) != want:
            raise CheckpointError(f"{path}: SHA-256 differs from the one in run.json; the file "
                                  "was changed after forcerl wrote it, and it holds pickles: "
                                  "refusing to load it")
    storage.check_episode_rows(run_dir, int(info.get("episodes_done", 0)))
    return cfg, info


def load_model(run_dir: Path, cfg: ExperimentConfig, info: dict[str, Any],
               env: Any = None) -> Any:
    """The saved model (and DQN's replay buffer) of a checked run folder."""
    from forcerl_cli.sb3_params import algorithm_class

    sb3_module()
    cls = algorithm_class(cfg.learning.algorithm)
    model = cls.load(Path(run_dir) / MODEL_FILE, env=env, device="cpu")
    if env is not None and info.get("replay_sha256") and hasattr(model, "load_replay_buffer"):
        model.load_replay_buffer(Path(run_dir) / REPLAY_FILE)
    return model


