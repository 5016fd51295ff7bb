"""Training runs of Stable-Baselines3 agents (DQN, PPO, A2C) on ``envs.WallPushEnv``.

The same run folder as a table's (``io.storage``), with the SB3 model in place of
``qtable.npz``:

==================  ==============================================================
config.yaml         the resolved experiment (``learning.algorithm``, the ``sb3`` section)
run.json            as for tables, plus algorithm, observation, env steps and the
                    SHA-256 of model.zip and replay_buffer.pkl
model.zip           ``model.save``: SB3's zip (network weights, optimiser, counters)
replay_buffer.pkl   DQN only: ``model.save_replay_buffer``
episodes.csv        one row per training episode, the table's columns (epsilon: DQN's
                    exploration rate; 0 for PPO and A2C, which sample their policy)
evaluations.csv     the greedy evaluation during training (``io.evaluations``)
tensorboard/        with ``sb3.tensorboard: true``: SB3's TensorBoard log, one run
                    ``<ALGO>_1`` that ``resume`` continues (same folder, env-step axis)
==================  ==============================================================

**Logging.** ``sb3.verbose`` (0, 1, 2) is SB3's: its training table and messages go to
stderr, beside the progress bar, so stdout keeps the summary (and ``--json``) alone.  The
logger (table and TensorBoard) gets SB3's keys (``rollout/ep_rew_mean`` from a
``VecMonitor``, ``train/loss``, ...) and forcerl's: ``rollout/filtered_reward`` (the
learning curve's filter), ``rollout/success_rate`` (the last 100 training episodes) and, at
each evaluation during training, ``eval/success_rate`` with its Wilson interval
(``eval/ci_low``, ``eval/ci_high``) and ``eval/episode``.

**Pickles.** SB3's zip holds cloudpickled objects (schedules, spaces) and the replay buffer
is a pickle: loading either runs code from the file.  forcerl therefore loads them only
from a run folder whose ``run.json`` names the algorithm and the files' SHA-256, written by
forcerl when it saved them (``load_sb3_run`` checks both before anything is unpickled).
Never resume or evaluate a run folder from an untrusted source.

**Budgets** stay in episodes: ``learn`` gets an upper bound of env steps and a callback
stops it after the last episode.  The schedules (DQN's ``exploration_fraction``) refer to
the run's planned budget, ``episodes.count`` x ``episodes.steps`` env steps counted from
the run's first step, whatever ``-n`` a single call has.  ``resume`` loads the model and the
replay buffer and calls ``learn(reset_num_timesteps=False)``, so the step counter, the
exploration schedule and the buffer continue where they were (SB3 alone would stretch the
schedule over the new, longer total).

**Determinism.** torch runs on one thread (``torch.set_num_threads(1)``) on the CPU, and
the model is seeded with the run's seed (Python, numpy, torch, the env starts), so the
same config and seed give the same weights, episodes and evaluations on one machine
(``tests/test_sb3.py``).  A resumed run continues the counters and the buffer but not the
random streams of an uninterrupted one, so it is not bit-identical to a longer run.
"""

from __future__ import annotations

import contextlib
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from forcerl_cli import __version__
from forcerl_cli.config import ExperimentConfig
from forcerl_cli.errors import ConfigError, SimulationError
from forcerl_cli.io import storage
from forcerl_cli.learners.sb3_files import (
    MODEL_FILE,
    REPLAY_FILE,
    load_model,
    load_sb3_run,
    sb3_module,
    sha256,
)

TENSORBOARD_DIR = "tensorboard"

def make_env(cfg: ExperimentConfig, seed: int) -> Any:
    """The SB3 vector env: ``sb3.n_envs`` copies of ``WallPushEnv``, seeded seed, seed+1, ..."""
    from stable_baselines3.common.vec_env import DummyVecEnv, VecMonitor

    from forcerl_cli.envs import WallPushEnv

    n = int(cfg.sb3.get("n_envs", 1))
    obs = cfg.learning.observation
    env = VecMonitor(DummyVecEnv([lambda: WallPushEnv(cfg, observation=obs)
                                  for _ in range(n)]))  # episode returns for SB3's logger
    env.seed(seed)
    return env


def tensorboard_dir(cfg: ExperimentConfig, run_dir: Path | None) -> str | None:
    """Where SB3 writes its TensorBoard log (``tensorboard_log``): the run folder's
    ``tensorboard/`` with ``sb3.tensorboard: true``, else None (no log)."""
    if run_dir is None or not cfg.sb3.get("tensorboard"):
        return None
    return str(Path(run_dir) / TENSORBOARD_DIR)


def sb3_output() -> contextlib.AbstractContextManager[Any]:
    """SB3 prints (its ``verbose`` table and messages) to stdout: send them to stderr."""
    return contextlib.redirect_stdout(sys.stderr)


def new_model(cfg: ExperimentConfig, run_dir: Path | None = None) -> Any:
    """A fresh SB3 model of ``learning.algorithm`` with the ``sb3`` hyperparameters, logging
    to TensorBoard in ``run_dir`` if the experiment asks for it."""
    from forcerl_cli.sb3_params import algorithm_class, constructor_kwargs

    sb3_module()
    cls = algorithm_class(cfg.learning.algorithm)
    kwargs = {"verbose": 0} | constructor_kwargs(cfg.sb3)
    try:
        with sb3_output():
            return cls("MlpPolicy", make_env(cfg, cfg.seed), seed=cfg.seed, device="cpu",
                       tensorboard_log=tensorboard_dir(cfg, run_dir), **kwargs)
    except (TypeError, ValueError, AssertionError) as exc:
        raise ConfigError(f"sb3: {cfg.learning.algorithm.upper()} refused the "
                          f"hyperparameters: {str(exc).splitlines()[0]}") from None


def run_sb3_training(cfg: ExperimentConfig, run_dir: Path, n_episodes: int,
                     sinks: Sequence[Any] = (), quiet: bool = False,
                     checkpoint_seconds: float = 10.0, label: str = "training",
                     eval_every: int | None = None, eval_starts: int | None = None,
                     should_stop: Any = None) -> dict[str, Any]:
    """Train (or, with a model in ``run_dir``, continue) an SB3 agent for ``n_episodes``."""
    from stable_baselines3.common.callbacks import BaseCallback

    from forcerl_cli.evaluation.during_training import (
        ModelProbe,
        eval_interval,
        next_eval,
        point,
    )
    from forcerl_cli.experiments.runner import greedy_summary, peak_rss_mib, stop_on_sigint
    from forcerl_cli.runs.evaluations import append_evaluations
    from forcerl_cli.viz.progress import Progress

    sb3_module()
    run_dir = Path(run_dir)
    resuming = (run_dir / MODEL_FILE).exists()
    if resuming:
        cfg, info = load_sb3_run(run_dir)
    else:
        info = storage.read_run_json(run_dir) if (run_dir / storage.RUN_FILE).exists() else {}
    done0 = int(info.get("episodes_done", 0))
    if resuming:
        with sb3_output():
            model = load_model(run_dir, cfg, info, env=make_env(cfg, cfg.seed + done0))
        # the folder it logs to now (the zip holds the path of the first training)
        model.tensorboard_log = tensorboard_dir(cfg, run_dir)
    else:
        model = new_model(cfg, run_dir)
    info.update(forcerl_version=__version__, experiment=cfg.name, seed=cfg.seed,
                fingerprint=cfg.fingerprint(), algorithm=cfg.learning.algorithm,
                observation=cfg.learning.observation, status="running")
    info.setdefault("created", storage.now())
    storage.write_run_json(run_dir, info | {"episodes_done": done0})
    every = eval_interval(cfg, eval_every)
    probe: list[ModelProbe] = []  # built at the first evaluation
    lam, lam_h = cfg.episodes.filter_lambda, cfg.episodes.filter_lambda_heavy
    bonus = cfg.learning.success_bonus
    target = done0 + n_episodes
    state = {"done": done0, "filtered": float(info.get("filtered", 0.0)),
             "filtered_heavy": float(info.get("filtered_heavy", 0.0)),
             "train_seconds": float(info.get("train_seconds", 0.0)),
             "eval_seconds": float(info.get("eval_seconds", 0.0)), "last_row": None}
    rows: list[tuple] = []
    eval_rows: list[dict[str, Any]] = []
    recent: list[int] = []
    n_envs = model.get_env().num_envs
    acc_r, acc_n = np.zeros(n_envs), np.zeros(n_envs, np.int64)

    def save(status: str) -> None:
        if rows:
            arr = np.array(rows, dtype=np.float64).reshape(-1, 7)
            storage.append_episodes(run_dir, {
                "episode": arr[:, 0].astype(np.int64), "mean_reward": arr[:, 1],
                "filtered": arr[:, 2], "filtered_heavy": arr[:, 3], "epsilon": arr[:, 4],
                "steps": arr[:, 5].astype(np.int64), "success": arr[:, 6].astype(np.int64)})
            rows.clear()
        append_evaluations(run_dir, eval_rows)
        eval_rows.clear()
        with storage.atomic_open(run_dir / MODEL_FILE) as f:
            model.save(f)
        info["model_sha256"] = sha256(run_dir / MODEL_FILE)
        if hasattr(model, "save_replay_buffer") and model.replay_buffer is not None:
            with storage.atomic_open(run_dir / REPLAY_FILE) as f:
                model.save_replay_buffer(f)
            info["replay_sha256"] = sha256(run_dir / REPLAY_FILE)
        info.update(status=status, episodes_done=state["done"], episodes_budget=target,
                    env_steps=int(model.num_timesteps),
                    train_seconds=round(state["train_seconds"], 4),
                    eval_seconds=round(state["eval_seconds"], 4),
                    filtered=state["filtered"], filtered_heavy=state["filtered_heavy"],
                    updated=storage.now())
        storage.write_run_json(run_dir, info)

    def evaluate_now() -> None:
        t0 = time.perf_counter()
        if not probe:
            probe.append(ModelProbe(cfg, eval_starts))
        k = probe[0].successes(model)
        row = point(state["done"], int(model.num_timesteps),
                    state["train_seconds"] + state["eval_seconds"], k, len(probe[0].starts))
        state["eval_seconds"] += time.perf_counter() - t0
        eval_rows.append(row)
        state["last_row"] = row
        for key in ("success_rate", "ci_low", "ci_high", "episode"):  # as SB3's EvalCallback
            model.logger.record(f"eval/{key}", row[key])
        with sb3_output():
            model.logger.dump(int(model.num_timesteps))
        for sink in sinks:
            if hasattr(sink, "evaluation"):
                sink.evaluation(cfg, row)

    class Episodes(BaseCallback):
        """Episode rows, evaluations, checkpoints, Ctrl-C and the episode budget."""

        def __init__(self, stop: list[bool], bar: Any):
            super().__init__()
            self.stop, self.bar = stop, bar
            self.t_last = time.perf_counter()
            self.last_save = time.monotonic()
            self.next_eval = next_eval(done0, every)

        def _on_training_start(self) -> None:
            # schedules (DQN's exploration) span the planned budget of the run, counted
            # from its first step, so a resumed run continues them where they were
            self.model._total_timesteps = schedule_steps

        def _on_step(self) -> bool:
            infos, dones = self.locals["infos"], self.locals["dones"]
            rewards = self.locals["rewards"]
            eps = float(getattr(self.model, "exploration_rate", 0.0))
            for i, d in enumerate(dones):
                success = bool(infos[i].get("success"))
                acc_r[i] += rewards[i] - (bonus if success else 0.0)
                acc_n[i] += 1
                if d:
                    state["done"] += 1
                    r = acc_r[i] / acc_n[i]
                    state["filtered"] = r * lam + state["filtered"] * (1 - lam)
                    state["filtered_heavy"] = r * lam_h + state["filtered_heavy"] * (1 - lam_h)
                    rows.append((state["done"], r, state["filtered"], state["filtered_heavy"],
                                 eps, acc_n[i], float(success)))
                    recent.append(int(success))
                    self.logger.record("rollout/filtered_reward", state["filtered"])
                    self.logger.record("rollout/success_rate", float(np.mean(recent[-100:])))
                    if state["done"] <= target:  # n_envs copies may end a few past it
                        self.bar.advance(1)
                    acc_r[i], acc_n[i] = 0.0, 0
                if infos[i].get("blown_up"):
                    raise SimulationError(
                        f"the simulation blew up in episode {state['done'] + 1}: lower "
                        f"wall.stiffness or simulation.dt (= {cfg.simulation.dt:g} s)")
            now = time.perf_counter()
            state["train_seconds"] += now - self.t_last
            if self.next_eval is not None and state["done"] >= min(self.next_eval, target):
                evaluate_now()
                self.next_eval = next_eval(state["done"], every)
            if self.stop[0] or (should_stop is not None and should_stop()):
                self.stop[0] = True
                return False
            if time.monotonic() - self.last_save > checkpoint_seconds:
                save("running")
                self.last_save = time.monotonic()
            self.t_last = time.perf_counter()
            return state["done"] < target

    status = "completed"
    budget = n_episodes * cfg.episodes.steps  # an upper bound: the callback ends learn
    schedule_steps = cfg.episodes.count * cfg.episodes.steps
    with stop_on_sigint() as stop, Progress(n_episodes, label, quiet=quiet) as bar:
        cb = Episodes(stop, bar)
        try:
            with sb3_output():  # entered inside the bar: SB3's lines print above it
                # one TensorBoard run <ALGO>_1: a resume (counters kept) continues it
                model.learn(total_timesteps=budget, callback=cb,
                            reset_num_timesteps=not resuming, progress_bar=False,
                            tb_log_name=cfg.learning.algorithm.upper())
        except SimulationError:
            model.logger.close()
            info.update(status="failed", updated=storage.now())
            storage.write_run_json(run_dir, info)
            raise
        if stop[0]:
            status = "interrupted"
        elif state["done"] < target:
            status = "interrupted"  # the step bound ran out first (cannot happen: steps >= 1)
        last = state["last_row"]
        if every is not None and (last is None or last["episode"] != state["done"]):
            evaluate_now()
    model.logger.close()
    for sink in sinks:
        sink.close(status)
    greedy = state["last_row"]
    save(status)
    success = np.array(recent[-100:])
    return greedy_summary(greedy) | {
        "peak_rss_mib": peak_rss_mib(),
        "eval_seconds": round(state["eval_seconds"], 4),
        "env_steps": int(model.num_timesteps),
        "run_dir": str(run_dir),
        "experiment": cfg.name,
        "algorithm": cfg.learning.algorithm,
        "status": status,
        "episodes_done": state["done"],
        "seed": cfg.seed,
        "train_seconds": round(state["train_seconds"], 4),
        "substeps": int(model.num_timesteps) * cfg.simulation.substeps_per_step,
        "ns_per_substep": round(1e9 * state["train_seconds"]
                                / max(1, model.num_timesteps * cfg.simulation.substeps_per_step),
                                1),
        "training_success_last_100": float(success.mean()) if len(success) else None,
        "final_filtered_reward": state["filtered"],
    }
