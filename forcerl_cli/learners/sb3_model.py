"""An SB3 agent built from a run's validated config: its vector env and a fresh model.

Everything an SB3 model needs besides its arrays (the algorithm, its hyperparameters, the
spaces, the optimizer's settings) comes from the config here; a checkpoint
(``sb3_checkpoint``) then fills in the arrays.  A planar experiment's env is
``envs.WallPushEnv``, a spatial one's ``envs.spatial.SpatialEnv`` (``make_env`` branches on
``config.is_spatial``), whose greedy policy ``spatial_act`` turns into the spatial test
protocol's (``evaluation.spatial``).
"""

from __future__ import annotations

import contextlib
import sys
from pathlib import Path
from typing import Any

import numpy as np

from forcerl_cli.config import ExperimentConfig, is_spatial
from forcerl_cli.errors import ConfigError

TENSORBOARD_DIR = "tensorboard"


def sb3_module() -> Any:
    """``stable_baselines3`` with torch set to one thread, or the one-line install hint."""
    from forcerl_cli.sb3_params import algorithm_class

    algorithm_class("dqn")  # raises the ConfigError with the install hint if missing
    import stable_baselines3
    import torch

    torch.set_num_threads(1)
    return stable_baselines3


def make_env(cfg: ExperimentConfig, seed: int) -> Any:
    """The SB3 vector env: ``sb3.n_envs`` copies of ``WallPushEnv`` (a spatial experiment:
    ``SpatialEnv``), seeded seed, seed+1, ..."""
    from stable_baselines3.common.vec_env import DummyVecEnv, VecMonitor

    n = int(cfg.sb3.get("n_envs", 1))
    if is_spatial(cfg):
        from forcerl_cli.envs.spatial import SpatialEnv

        factory: Any = lambda: SpatialEnv(cfg)  # noqa: E731
    else:
        from forcerl_cli.envs import WallPushEnv

        obs = cfg.learning.observation
        factory = lambda: WallPushEnv(cfg, observation=obs)  # noqa: E731
    env = VecMonitor(DummyVecEnv([factory for _ in range(n)]))  # returns for SB3's logger
    env.seed(seed)
    return env


def substeps_per_step(cfg: ExperimentConfig) -> int:
    """Physics substeps per env step, planar or spatial."""
    sim: Any = cfg.simulation
    return int(sim.substeps if is_spatial(cfg) else sim.substeps_per_step)


def spatial_act(cfg: Any, model: Any) -> Any:
    """The greedy (deterministic) policy of ``model`` on a spatial experiment ``cfg``, as the
    spatial test protocol calls it: observations (n, n_obs) -> direction indices (n,) or
    forces (n, 3) [N], a continuous action scaled as the env scales it
    (``envs.spatial.forces``)."""
    from forcerl_cli.envs.spatial import forces

    continuous, force = cfg.control.actions == "continuous", cfg.control.force

    def act(obs: np.ndarray) -> np.ndarray:
        a, _ = model.predict(np.asarray(obs, dtype=np.float32), deterministic=True)
        if continuous:
            return forces(a, len(obs), force)
        return np.asarray(a, dtype=np.int64).reshape(len(obs))

    return act


def tensorboard_dir(cfg: ExperimentConfig, run_dir: Path | None) -> str | None:
    """Where SB3 writes its TensorBoard log (``tensorboard_log``): the run folder's
    ``tensorboard/`` with ``sb3.tensorboard: true``, else None (no log)."""
    if run_dir is None or not cfg.sb3.get("tensorboard"):
        return None
    return str(Path(run_dir) / TENSORBOARD_DIR)


def sb3_output() -> contextlib.AbstractContextManager[Any]:
    """SB3 prints (its ``verbose`` table and messages) to stdout: send them to stderr."""
    return contextlib.redirect_stdout(sys.stderr)


def new_model(cfg: ExperimentConfig, run_dir: Path | None = None, env: Any = None) -> Any:
    """A fresh SB3 model of ``learning.algorithm`` with the ``sb3`` hyperparameters, on
    ``env`` (default: ``make_env`` at the run's seed), logging to TensorBoard in
    ``run_dir`` if the experiment asks for it.  Seeded with the run's seed."""
    from forcerl_cli.sb3_params import algorithm_class, constructor_kwargs

    sb3_module()
    cls = algorithm_class(cfg.learning.algorithm)
    kwargs = {"verbose": 0} | constructor_kwargs(cfg.sb3)
    env = env if env is not None else make_env(cfg, cfg.seed)  # its own errors as they are
    try:
        with sb3_output():
            return cls("MlpPolicy", env, seed=cfg.seed, device="cpu",
                       tensorboard_log=tensorboard_dir(cfg, run_dir), **kwargs)
    except (TypeError, ValueError, AssertionError) as exc:
        raise ConfigError(f"sb3: {cfg.learning.algorithm.upper()} refused the "
                          f"hyperparameters: {str(exc).splitlines()[0]}") from None
