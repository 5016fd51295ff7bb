"""An SB3 run folder's learner files, opened without running code from them.

Runs written by this forcerl hold one ``sb3_checkpoint.npz`` (``learners.sb3_checkpoint``:
plain arrays and JSON scalars, no pickle), whose agent is rebuilt from the run's validated
``config.yaml`` and then filled from the checked arrays.

Runs written by an older forcerl hold ``model.zip`` (SB3's zip: cloudpickled schedules and
spaces) and DQN's ``replay_buffer.pkl`` (a pickle).  Unpickling runs code from the file,
and a SHA-256 in the same folder's run.json proves nothing (whoever crafted the file can
rewrite it), so they are loaded only with ``trust_pickles`` (``--trust-pickles``), and then
only when their recorded hashes match.  ``forcerl resume --trust-pickles`` converts such a
run: its next checkpoint is ``sb3_checkpoint.npz`` and the pickles are removed.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
from pathlib import Path
from typing import Any

from forcerl_cli.config import ExperimentConfig, load_experiment
from forcerl_cli.errors import CheckpointError, ConfigError
from forcerl_cli.io import storage
from forcerl_cli.learners import sb3_checkpoint
from forcerl_cli.learners.sb3_checkpoint import CHECKPOINT_FILE
from forcerl_cli.learners.sb3_model import (
    make_env,
    new_model,
    sb3_module,
    sb3_output,
    substeps_per_step,
)

MODEL_FILE = "model.zip"
REPLAY_FILE = "replay_buffer.pkl"
PICKLE_FILES = (MODEL_FILE, REPLAY_FILE)
TRUST_FLAG = "--trust-pickles"


def is_sb3_run(run_dir: Path) -> bool:
    """A run folder of an SB3 learner (its checkpoint, or an older model file; no Q-table)."""
    run_dir = Path(run_dir)
    return ((run_dir / CHECKPOINT_FILE).exists() or (run_dir / MODEL_FILE).exists()) \
        and not (run_dir / storage.QTABLE_FILE).exists()


def sha256(path: Path) -> str:
    h = hashlib.sha256()
    with path.open("rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def load_sb3_run(run_dir: Path, trust_pickles: bool = False
                 ) -> tuple[ExperimentConfig, dict[str, Any]]:
    """The config of an SB3 run folder and its run.json, whose counters
    (``episodes_done``, ``env_steps``, ``filtered``, ``filtered_heavy``) are the
    checkpoint's own; ``format`` says which files ``load_model`` reads (``npz`` or
    ``pickle``).  Checked before anything else is read; a folder with only pickles is
    refused without ``trust_pickles``."""
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise CheckpointError(f"{run_dir}: no such run folder")
    info = storage.read_run_json(run_dir)
    try:
        cfg = load_experiment(run_dir / storage.CONFIG_FILE)
    except ConfigError as exc:
        first = exc.problems[0].removeprefix(f"{run_dir / storage.CONFIG_FILE}: ")
        raise CheckpointError(f"{run_dir / storage.CONFIG_FILE}: invalid: {first}") from None
    from forcerl_cli.sb3_params import ALGORITHMS

    algo = cfg.learning.algorithm
    if info.get("algorithm") != algo or algo not in ALGORITHMS:
        raise CheckpointError(f"{run_dir}: run.json names algorithm "
                              f"{info.get('algorithm')!r}, config.yaml {algo!r}; not an SB3 "
                              "run written by forcerl")
    if (run_dir / CHECKPOINT_FILE).exists():
        meta = sb3_checkpoint.read_meta(run_dir / CHECKPOINT_FILE, cfg)
        said = int(info.get("episodes_done", 0))
        if said > meta["episodes_done"]:  # behind is a kill between the two; ahead, never
            raise CheckpointError(
                f"{run_dir / storage.RUN_FILE}: episodes_done = {said}, ahead of its "
                f"checkpoint's {meta['episodes_done']} (which episodes.csv is checked "
                "against); forcerl writes run.json after the checkpoint, never before")
        info = info | {"format": "npz", "episodes_done": meta["episodes_done"],
                       "env_steps": meta["num_timesteps"], "filtered": meta["filtered"],
                       "filtered_heavy": meta["filtered_heavy"],
                       "substeps": meta["num_timesteps"] * substeps_per_step(cfg),
                       "checkpoint_meta": meta}
    else:
        _check_pickles(run_dir, info, trust_pickles)
        info = info | {"format": "pickle"}
    storage.check_episode_rows(run_dir, int(info.get("episodes_done", 0)))
    return cfg, info


def _check_pickles(run_dir: Path, info: dict[str, Any], trust: bool) -> None:
    if not trust:
        raise CheckpointError(
            f"{run_dir / MODEL_FILE}: an SB3 model written by an older forcerl, in SB3's "
            f"zip, which holds pickles: loading it runs code from the file; refused without "
            f"{TRUST_FLAG} (only for a run you made yourself or trust: a resume with it "
            "rewrites the run without pickles)")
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


def load_model(run_dir: Path, cfg: ExperimentConfig, info: dict[str, Any], env: Any = None,
               *, run_log: Path | None = None) -> Any:
    """The saved agent of a folder checked by ``load_sb3_run`` (``info`` is what it
    returned).  Without ``env``, the policy alone (to evaluate it); with ``env``, everything
    a resume continues: optimizer, counters, DQN's replay buffer, random generators."""
    run_dir = Path(run_dir)
    sb3_module()
    if info.get("format") == "npz":
        model = new_model(cfg, run_log, env=env if env is not None else make_env(cfg, cfg.seed))
        sb3_checkpoint.load_into(run_dir / CHECKPOINT_FILE, model, info["checkpoint_meta"],
                                 training=env is not None)
        return model
    if info.get("format") != "pickle":
        raise CheckpointError(f"{run_dir}: not checked by load_sb3_run")
    from forcerl_cli.sb3_params import algorithm_class

    cls = algorithm_class(cfg.learning.algorithm)
    with sb3_output():
        model = cls.load(run_dir / MODEL_FILE, env=env, device="cpu")
    if env is not None and info.get("replay_sha256") and hasattr(model, "load_replay_buffer"):
        model.load_replay_buffer(run_dir / REPLAY_FILE)
    return model


def remove_pickles(run_dir: Path) -> dict[str, Any]:
    """Delete an older run's pickles once its checkpoint is ``sb3_checkpoint.npz``; the
    run.json fields that named them (cleared)."""
    for name in PICKLE_FILES:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(Path(run_dir) / name)
    return {"model_sha256": None, "replay_sha256": None}
