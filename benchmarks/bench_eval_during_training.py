"""What the greedy evaluation during training costs at its default (a tenth of the run,
20 starts), for the table presets and the SB3 learners.

Prints, per experiment: the training loop's seconds, the evaluations' seconds and their
ratio (the run of median total of 5 for the tables); with ``--command`` also the end-to-end
wall time of ``forcerl train`` with the evaluation off and at the default (median of 5).
Each figure is a whole run, not a rate; the 1-minute load average over its runs is printed
beside it.  Run from the repository root:

    PYTHONPATH=$PWD python benchmarks/bench_eval_during_training.py [--sb3] [--command]
    PYTHONPATH=$PWD python benchmarks/bench_eval_during_training.py --contention

``--contention`` runs it all while a busy process holds one CPU.
"""

from __future__ import annotations

import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import sustained

from forcerl_cli.config import load_experiment
from forcerl_cli.evaluation.during_training import eval_interval
from forcerl_cli.learners.select import is_tabular
from forcerl_cli.runs.training import train_new

LOADS: list[float] = []


def loop(preset: str, overrides: list[str]) -> tuple[float, float]:
    """(training, evaluating) seconds of the run whose total is the median of the repeats."""
    cfg = load_experiment(preset, overrides)
    pairs = []
    for _ in range(sustained.MIN_REPEATS if is_tabular(cfg) else 1):
        LOADS.append(sustained.load())
        with tempfile.TemporaryDirectory() as d:
            s = train_new(Path(d), cfg, cfg.episodes.count)
        pairs.append((s.train_seconds, s.eval_seconds))
    pairs.sort(key=sum)
    return pairs[len(pairs) // 2]


def command(preset: str, every: int) -> float:
    times = []
    for _ in range(sustained.MIN_REPEATS):
        LOADS.append(sustained.load())
        with tempfile.TemporaryDirectory() as d:
            t0 = time.perf_counter()
            subprocess.run([sys.executable, "-m", "forcerl_cli", "train", preset, "-q",
                            "--eval-every", str(every), "--runs-dir", d], check=True,
                           capture_output=True)
            times.append(time.perf_counter() - t0)
    return statistics.median(times)


def load_text() -> str:
    text = f"load {min(LOADS):.1f}-{max(LOADS):.1f}"
    LOADS.clear()
    return text


def main() -> None:
    with sustained.Contention("--contention" in sys.argv) as contention:
        print(contention.text())
        table()


def table() -> None:
    whole = "--command" in sys.argv
    print("| experiment | episodes | evaluations | training loop | evaluating | ratio |"
          + (" `forcerl train`, evaluation off -> default |" if whole else "") + " load |")
    print("|---|---|---|---|---|---|" + ("---|" if whole else "") + "---|")
    for preset in ("thesis", "recommended", "fast"):
        loop(preset, [])  # compile
        LOADS.clear()
        t, e = loop(preset, [])
        cfg = load_experiment(preset)
        k = len(range(eval_interval(cfg), cfg.episodes.count + 1, eval_interval(cfg)))
        line = (f"| {preset} | {cfg.episodes.count:,} | {k} x 20 starts | {t:.3f} s | "
                f"{e:.3f} s | {e / t:.0%} |")
        if whole:
            off, on = command(preset, -1), command(preset, 0)
            line += f" {off:.2f} s -> {on:.2f} s (+{(on - off) / off:.0%}) |"
        print(line + f" {load_text()} |", flush=True)
    if "--sb3" in sys.argv:
        for algo in ("dqn", "ppo", "a2c"):
            t, e = loop("fast", [f"learning.algorithm={algo}"])
            print(f"| fast, {algo} | 1,000 | 10 x 20 starts | {t:.2f} s | {e:.2f} s | "
                  f"{e / t:.0%} | {load_text()} |", flush=True)


if __name__ == "__main__":
    main()
