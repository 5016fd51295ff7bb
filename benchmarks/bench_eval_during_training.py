"""What the greedy evaluation during training costs at its default (a tenth of the run,
20 starts), for the table presets and the SB3 learners.

Prints, per experiment: the training loop's seconds, the evaluations' seconds and their
ratio (best of 3 for the tables); with ``--command`` also the end-to-end wall time of
``forcerl train`` with the evaluation off and at the default.  Run from the repository root:

    PYTHONPATH=$PWD python benchmarks/bench_eval_during_training.py [--sb3] [--command]
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
import time
from pathlib import Path

from forcerl_cli.config import load_experiment
from forcerl_cli.evaluation.during_training import eval_interval
from forcerl_cli.learners.select import is_tabular
from forcerl_cli.runs.training import train_new


def loop(preset: str, overrides: list[str]) -> tuple[float, float]:
    cfg = load_experiment(preset, overrides)
    best = None
    for _ in range(3 if is_tabular(cfg) else 1):
        with tempfile.TemporaryDirectory() as d:
            s = train_new(Path(d), cfg, cfg.episodes.count)
        pair = (s.train_seconds, s.eval_seconds)
        best = pair if best is None or sum(pair) < sum(best) else best
    return best


def command(preset: str, every: int) -> float:
    times = []
    for _ in range(3):
        with tempfile.TemporaryDirectory() as d:
            t0 = time.perf_counter()
            subprocess.run([sys.executable, "-m", "forcerl_cli", "train", preset, "-q",
                            "--eval-every", str(every), "--runs-dir", d], check=True,
                           capture_output=True)
            times.append(time.perf_counter() - t0)
    return min(times)


def main() -> None:
    whole = "--command" in sys.argv
    print("| experiment | episodes | evaluations | training loop | evaluating | ratio |"
          + (" `forcerl train`, evaluation off -> default |" if whole else ""))
    print("|---|---|---|---|---|---|" + ("---|" if whole else ""))
    for preset in ("thesis", "recommended", "fast"):
        loop(preset, [])  # compile
        t, e = loop(preset, [])
        cfg = load_experiment(preset)
        k = len(range(eval_interval(cfg), cfg.episodes.count + 1, eval_interval(cfg)))
        line = (f"| {preset} | {cfg.episodes.count:,} | {k} x 20 starts | {t:.3f} s | "
                f"{e:.3f} s | {e / t:.0%} |")
        if whole:
            off, on = command(preset, -1), command(preset, 0)
            line += f" {off:.2f} s -> {on:.2f} s (+{(on - off) / off:.0%}) |"
        print(line, flush=True)
    if "--sb3" in sys.argv:
        for algo in ("dqn", "ppo", "a2c"):
            t, e = loop("fast", [f"learning.algorithm={algo}"])
            print(f"| fast, {algo} | 1,000 | 10 x 20 starts | {t:.2f} s | {e:.2f} s | "
                  f"{e / t:.0%} |", flush=True)


if __name__ == "__main__":
    main()
