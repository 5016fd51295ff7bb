"""Stable-Baselines3's DQN, PPO and A2C with SB3's own default hyperparameters on the env.

Nothing is tuned: each agent is ``ALGO("MlpPolicy", env, seed=seed)`` on
``gymnasium.make("forcerl/WallPush-v0", experiment=...)`` (default: the env's default
experiment), with ``torch.set_num_threads(1)``; SB3's defaults include gamma 0.99.  At each
checkpoint the greedy policy is scored by the project's evaluation protocol through the env
(``evaluation.any_policy.evaluate_policy``: the experiment's 200 evaluation starts, its
horizon), and a table prints the greedy success per algorithm, seed and checkpoint, with the
mean and the worst seed.

    python benchmarks/sb3_defaults.py                                 # env default, 100k steps
    python benchmarks/sb3_defaults.py --algos ppo --seeds 0 --checkpoints 100000,1000000
    python benchmarks/sb3_defaults.py --experiment fast               # the thesis's reward
    python benchmarks/sb3_defaults.py --overrides learning.reward=sparse --seeds 100,101
    python benchmarks/sb3_defaults.py --observation continuous --algos a2c --seeds 2

``--overrides`` are the CLI's ``key=value`` on the experiment (e.g. the reward's
``learning.success_bonus``).  ``--json FILE`` also writes the rows.
"""

from __future__ import annotations

import argparse
import functools
import json
import sys
import time
from collections.abc import Callable
from typing import Any

ALGOS = ("dqn", "ppo", "a2c")


def train_and_score(algo: str, seed: int, checkpoints: list[int], experiment: str | None,
                    overrides: list[str], observation: str = "discrete"
                    ) -> list[dict[str, Any]]:
    """One SB3 agent with SB3's defaults, scored at every checkpoint (env steps), seeing the
    env's ``observation`` (discrete: the state index; continuous: the float vector)."""
    import gymnasium as gym

    import forcerl_cli  # noqa: F401  (registers the env)
    from forcerl_cli.evaluation.any_policy import evaluate_policy
    from forcerl_cli.registration import ENV_ID

    kwargs: dict[str, Any] = {} if experiment is None else {"experiment": experiment}
    env = gym.make(ENV_ID, overrides=overrides, observation=observation, **kwargs)
    return learn_and_score(algo, seed, checkpoints, env, overrides,
                           lambda cfg, model: (evaluate_policy(cfg, model,
                                                               observation=observation),
                                               {"observation": observation}))


def learn_and_score(algo: str, seed: int, checkpoints: list[int], env: Any,
                    overrides: list[str],
                    evaluate: Callable[[Any, Any], tuple[Any, dict[str, Any]]]
                    ) -> list[dict[str, Any]]:
    """SB3's ``algo`` with its defaults on ``env``, one row at every checkpoint (env steps):
    ``evaluate(cfg, model)`` -> (a result with ``success_rate``, extra row fields)."""
    import stable_baselines3
    import torch
    from stable_baselines3.common.callbacks import BaseCallback

    torch.set_num_threads(1)
    cfg = env.unwrapped.cfg
    model = getattr(stable_baselines3, algo.upper())("MlpPolicy", env, seed=seed)
    rows: list[dict[str, Any]] = []
    t0 = time.perf_counter()

    def score() -> None:
        result, extra = evaluate(cfg, model)
        rows.append({"algo": algo, "seed": seed, "steps": int(model.num_timesteps),
                     "success": result.success_rate, "experiment": cfg.name, **extra,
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


def table(rows: list[dict[str, Any]]) -> str:
    """Greedy success per algorithm and checkpoint: every seed, the mean, the worst."""
    lines = ["| algorithm | env steps | seeds | per seed | mean | worst |",
             "|---|---|---|---|---|---|"]
    keys = sorted({(r["algo"], r["steps"]) for r in rows},  # others' (sac, td3) last
                  key=lambda k: (ALGOS.index(k[0]) if k[0] in ALGOS else len(ALGOS), k))
    for algo, steps in keys:
        cell = sorted((r for r in rows if (r["algo"], r["steps"]) == (algo, steps)),
                      key=lambda r: r["seed"])
        rates = [r["success"] for r in cell]
        lines.append(f"| {algo.upper()} | {steps:,} | {', '.join(str(r['seed']) for r in cell)} "
                     f"| {' '.join(f'{v:.1%}' for v in rates)} | "
                     f"{sum(rates) / len(rates):.1%} | {min(rates):.1%} |")
    return "\n".join(lines)


def main(doc: str = __doc__, algos: tuple[str, ...] = ALGOS, default_algos: str | None = None,
         default_seeds: str = "0,1,2", train: Any = None,
         note: str = "SB3 defaults (gamma 0.99), MlpPolicy, {observation} observation; greedy "
                     "success on the experiment's 200 evaluation starts") -> None:
    """The command line; ``benchmarks/spatial_sb3.py`` runs it with its own ``train`` and
    ``note`` (and without ``--observation``, which only this env has: the default ``note``'s
    ``{observation}`` names it)."""
    own = train is None
    ap = argparse.ArgumentParser(description=doc.split("\n", 1)[0])
    if own:
        ap.add_argument("--observation", choices=("discrete", "continuous"),
                        default="discrete", help="what the agent sees (the env's default: "
                        "discrete, the state index one-hot; continuous: the float vector)")
    ap.add_argument("--algos", default=default_algos or ",".join(algos),
                    help="comma-separated: " + ",".join(algos))
    ap.add_argument("--seeds", default=default_seeds, help="comma-separated training seeds")
    ap.add_argument("--checkpoints", default="100000",
                    help="comma-separated env steps at which to evaluate (the last ends it)")
    ap.add_argument("--experiment", default=None, help="default: the env's default")
    ap.add_argument("--overrides", nargs="*", default=[], help="key=value on the experiment")
    ap.add_argument("--json", default=None, help="also write the rows to this file")
    args = ap.parse_args()
    if own:
        train = functools.partial(train_and_score, observation=args.observation)
        note = note.format(observation=args.observation)
    chosen = args.algos.split(",")
    if bad := [a for a in chosen if a not in algos]:
        ap.error(f"--algos {','.join(bad)}: choose from {', '.join(algos)}")
    seeds = [int(s) for s in args.seeds.split(",")]
    checkpoints = sorted(int(c) for c in args.checkpoints.split(","))
    rows = [row for algo in chosen for seed in seeds
            for row in train(algo, seed, checkpoints, args.experiment, args.overrides)]
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=1)
    name = rows[0]["experiment"] if rows else "?"
    print(f"experiment {name}, reward {rows[0]['reward'] if rows else '?'}, overrides "
          f"{' '.join(args.overrides) or 'none'}; {note}")
    print(table(rows))


if __name__ == "__main__":
    main()
