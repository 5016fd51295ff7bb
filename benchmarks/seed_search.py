"""Per-seed greedy success of an experiment and of variants of it: a search by hand that
looks at the worst seed, not only at the mean.

Each variant (a space-separated list of ``key=value`` overrides; ``""`` is the experiment
as it is) trains one table per seed, in memory, with the same compiled loop as ``forcerl
train``, and tests its greedy policy on ``--starts`` evaluation starts (the experiment's
``evaluation.seed``).  One line per variant: the mean, the worst seed, the 10 % quantile,
how many seeds fall below ``--floor``, and every seed's success.  Choose settings with it on
tuning seeds only; claim them on others (``benchmarks/claims.py``).  Usage::

    python benchmarks/seed_search.py experiments/fast-300.yaml --seeds 0-29 \\
        "" "learning.gamma=0.85" "learning.tool_bin_width=0.14 episodes.steps=26"
"""

from __future__ import annotations

import argparse
import time
from multiprocessing import Pool

import numpy as np

from forcerl_cli.config import load_experiment
from forcerl_cli.evaluation.protocol import evaluate, parse_policy
from forcerl_cli.rl.learning import AgentState, train
from forcerl_cli.runs.groups import parse_seeds


def seed_success(job: tuple[str, tuple[str, ...], int, int]) -> float:
    """Greedy success of one seed's table after ``episodes.count`` episodes."""
    experiment, overrides, seed, starts = job
    cfg = load_experiment(experiment, [*overrides, f"seed={seed}"])
    agent = AgentState.new(cfg)
    for _ in train(cfg, agent, cfg.episodes.count):
        pass
    return evaluate(cfg, parse_policy("greedy", cfg.control.n_actions), guide=agent.guide,
                    n_starts=starts).success_rate


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("experiment")
    ap.add_argument("variants", nargs="*", default=[""],
                    help='override lists, e.g. "learning.gamma=0.85 episodes.steps=26"')
    ap.add_argument("--seeds", default="0-29", help="tuning seeds [default: 0-29]")
    ap.add_argument("--starts", type=int, default=200, help="evaluation starts per seed")
    ap.add_argument("--floor", type=float, default=0.9, help="count the seeds below this")
    ap.add_argument("--jobs", type=int, default=2, help="worker processes [default: 2]")
    args = ap.parse_intermixed_args()
    seeds = parse_seeds(args.seeds)
    print(f"{args.experiment}, seeds {args.seeds}, {args.starts} starts each")
    with Pool(args.jobs) as pool:
        for variant in args.variants:
            t0 = time.perf_counter()
            ov = tuple(variant.split())
            a = np.array(pool.map(seed_success,
                                  [(args.experiment, ov, s, args.starts) for s in seeds]))
            print(f"{variant or '(as is)'}: mean {a.mean():.2%}, worst {a.min():.1%} (seed "
                  f"{seeds[int(a.argmin())]}), 10 % quantile {np.quantile(a, 0.1):.1%}, "
                  f"{int((a < args.floor).sum())} below {args.floor:.0%} "
                  f"[{time.perf_counter() - t0:.0f} s]\n    "
                  + " ".join(f"{100 * x:.1f}" for x in a), flush=True)


if __name__ == "__main__":
    main()
