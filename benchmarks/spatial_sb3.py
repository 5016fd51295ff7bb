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

from collections import Counter
from typing import Any

import sb3_defaults

ALGOS = ("dqn", "ppo", "a2c", "sac", "td3")


def train_and_score(algo: str, seed: int, checkpoints: list[int], experiment: str | None,
                    overrides: list[str]) -> list[dict[str, Any]]:
    """One SB3 agent with SB3's defaults, scored at every checkpoint (env steps)."""
    import gymnasium as gym

    import forcerl_cli  # noqa: F401  (registers the env)
    from forcerl_cli.evaluation.spatial import evaluate_spatial_policy
    from forcerl_cli.learners.sb3_model import spatial_act
    from forcerl_cli.registration import PLATE_ENV_ID

    def evaluate(cfg: Any, model: Any) -> tuple[Any, dict[str, Any]]:
        result = evaluate_spatial_policy(cfg, spatial_act(cfg, model))
        return result, {"outcomes": dict(Counter(r.outcome for r in result.starts))}

    kwargs: dict[str, Any] = {} if experiment is None else {"cfg": experiment}
    env = gym.make(PLATE_ENV_ID, overrides=overrides, **kwargs)
    return sb3_defaults.learn_and_score(algo, seed, checkpoints, env, overrides, evaluate)


def main() -> None:
    sb3_defaults.main(__doc__, ALGOS, default_algos="ppo", default_seeds="0,1",
                      train=train_and_score, note="SB3 defaults, MlpPolicy; greedy success on "
                      "the experiment's evaluation starts")


if __name__ == "__main__":
    main()
