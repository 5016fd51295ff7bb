"""Cost of the outputs: MCAP tracing and Rerun recording on a training run, evaluation
speed, and the replay of a large trace.

    python benchmarks/bench_outputs.py [--repeats 5]

Prints the wall time of `forcerl train experiments/thesis.yaml` (1000 episodes) without
tracing, with the default trace and with `--rerun-save`, each as best and median of the
repeats with the overhead against no tracing; 200 evaluation starts x 6 s; and
`forcerl replay` of an eval.mcap holding one million 1 ms samples (167 traced starts).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
THESIS = str(ROOT / "experiments" / "thesis.yaml")


def forcerl(*args: str, cwd: str, env: dict[str, str] | None = None) -> tuple[float, str]:
    t0 = time.perf_counter()
    out = subprocess.run([sys.executable, "-m", "forcerl_cli", *args], cwd=cwd, check=True,
                         capture_output=True, text=True, env=env)
    return time.perf_counter() - t0, out.stdout


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    env = dict(os.environ)
    env.pop("RERUN", None)
    with tempfile.TemporaryDirectory() as tmp:
        forcerl("train", THESIS, "-q", "--trace-episodes", "last", cwd=tmp)  # compile all
        variants = {"no trace": ["--no-trace"], "default trace": [],
                    "--rerun-save": ["--no-trace", "--rerun-save", "t.rrd"]}
        times: dict[str, list[float]] = {k: [] for k in variants}
        for _ in range(args.repeats):  # interleaved, so load changes hit every variant
            for name, extra in variants.items():
                times[name].append(forcerl("train", THESIS, "-q", *extra, cwd=tmp, env=env)[0])
        base = min(times["no trace"])
        print("forcerl train experiments/thesis.yaml (1000 episodes), wall time:")
        for name, t in times.items():
            print(f"  {name:14s} best {min(t):.2f} s, median {statistics.median(t):.2f} s, "
                  f"overhead {100 * (min(t) / base - 1):+.0f} % (best vs best)")

        _, out = forcerl("train", THESIS, "-q", "--json", "--no-trace", cwd=tmp)
        run = json.loads(out)["run_dir"]
        from forcerl_cli.evaluation.protocol import evaluate, parse_policy
        from forcerl_cli.learners.qtable import load_run

        cfg, agent, _ = load_run(Path(tmp) / run)
        evaluate(cfg, parse_policy("greedy", 37), guide=agent.guide, n_starts=5)  # compile
        secs = []
        for _ in range(5):
            t0 = time.perf_counter()
            evaluate(cfg, parse_policy("greedy", 37), guide=agent.guide, n_starts=200)
            secs.append(time.perf_counter() - t0)
        print(f"evaluate, 200 starts x 6 s (in process): best {min(secs):.3f} s")

        forcerl("evaluate", run, "--starts", "167", "--trace", "all", "--name", "big", cwd=tmp)
        trace = Path(tmp) / run / "eval" / "big" / "eval.mcap"
        size = trace.stat().st_size / 1e6
        secs = [forcerl("replay", str(trace), "--rrd", "big.rrd", cwd=tmp)[0] for _ in range(3)]
        print(f"forcerl replay of eval.mcap with 1,002,000 samples ({size:.0f} MB): "
              f"best {min(secs):.2f} s (wall, process start included)")


if __name__ == "__main__":
    main()
