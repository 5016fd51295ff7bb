"""Stable-Baselines3 agents with SB3's own default hyperparameters on the spatial env.

Nothing is tuned: each agent is ``ALGO("MlpPolicy", env, seed=seed)`` on
``gymnasium.make("forcerl/PandaPlate-v0", cfg=..., overrides=...)`` (default: the env's
default experiment), with ``torch.set_num_threads(1)``.  At each checkpoint the greedy
(deterministic) policy is scored by the spatial test protocol
(``evaluation.spatial.evaluate_spatial_policy``: the experiment's ``evaluation.starts``
starts drawn with ``evaluation.seed``, its horizon), and a table prints the greedy success
per algorithm, seed and checkpoint, with the mean and the worst seed.

    python benchmarks/spatial_sb3.py --algos ppo --seeds 0,1 --checkpoints 50000,100000
    python benchmarks/spatial_sb3.py --algos sac --overrides control.actions=continuous \\
        learning.algorithm=sac

``--json FILE`` also writes the rows.
"""

from __future__ import annotations

import json
import sys
import time
from collections import Counter
from typing import Any

import sb3_defaults

ALGOS = ("dqn", "ppo", "a2c", "sac", "td3")


def train_and_score(algo: str, seed: int, checkpoints: list[int], experiment: str | None,
                    overrides: list[str]) -> list[dict[str, Any]]:
    """One SB3 agent with SB3's defaults, scored at every checkpoint (env steps)."""
    import gymnasium as gym
    import numpy as np
    import stable_baselines3
    import torch
    from stable_baselines3.common.callbacks import BaseCallback

    import forcerl_cli  # noqa: F401  (registers the env)
    from forcerl_cli.envs.spatial import forces
    from forcerl_cli.evaluation.spatial import evaluate_spatial_policy
    from forcerl_cli.registration import PLATE_ENV_ID

    torch.set_num_threads(1)
    kwargs: dict[str, Any] = {} if experiment is None else {"cfg": experiment}
    env = gym.make(PLATE_ENV_ID, overrides=overrides, **kwargs)
    cfg = env.unwrapped.cfg
    model = getattr(stable_baselines3, algo.upper())("MlpPolicy", env, seed=seed)
    continuous = cfg.control.actions == "continuous"
    rows: list[dict[str, Any]] = []
    t0 = time.perf_counter()

    def act(obs: np.ndarray) -> np.ndarray:
        a, _ = model.predict(obs.astype(np.float32), deterministic=True)
        return forces(a, len(obs), cfg.control.force) if continuous else a

    def score() -> None:
        result = evaluate_spatial_policy(cfg, act)
        rows.append({"algo": algo, "seed": seed, "steps": int(model.num_timesteps),
                     "success": result.success_rate, "experiment": cfg.name,
                     "outcomes": dict(Counter(r.outcome for r in result.starts)),
                     "reward": cfg.learning.reward, "overrides": overrides,
                     "seconds": round(time.perf_counter() - t0, 1)})
        print(json.dumps(rows[-1]), file=sys.stderr, flush=True)

    class AtCheckpoints(BaseCallback):
        def _on_step(self) -> bool:
            if self.num_timesteps in checkpoints:
                score()
            return True

    model.learn(total_timesteps=max(checkpoints), callback=AtCheckpoints())
    return rows


def main() -> None:
    sb3_defaults.main(__doc__, ALGOS, default_algos="ppo", default_seeds="0,1",
                      train=train_and_score, note="SB3 defaults, MlpPolicy; greedy success on "
                      "the experiment's evaluation starts")


if __name__ == "__main__":
    main()
