"""Cost of the outputs: MCAP tracing and Rerun recording on a training run, evaluation
speed, and the replay of a large trace.

    python benchmarks/bench_outputs.py [--seconds 1] [--repeats 5] [--contention]

Prints the wall time of `forcerl train experiments/thesis.yaml` (1000 episodes) without
tracing, with the default trace and with `--rerun-save`, each as the median and worst of
the repeats (interleaved) with the overhead against no tracing (median vs median);
evaluation speed in starts x 6 s per second, sustained (the median of ``--repeats`` windows
of at least ``--seconds``, ``sustained.py``); and `forcerl replay` of an eval.mcap holding
one million 1 ms samples (167 traced starts), median of the repeats.  The 1-minute load
average is printed beside each figure.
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

import sustained

ROOT = Path(__file__).resolve().parents[1]
THESIS = str(ROOT / "experiments" / "thesis.yaml")


def forcerl(*args: str, cwd: str, env: dict[str, str] | None = None) -> tuple[float, str]:
    t0 = time.perf_counter()
    out = subprocess.run([sys.executable, "-m", "forcerl_cli", *args], cwd=cwd, check=True,
                         capture_output=True, text=True, env=env)
    return time.perf_counter() - t0, out.stdout


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sustained.add_arguments(ap)
    args = ap.parse_args()
    sustained.check_arguments(ap, args)
    with sustained.Contention(args.contention) as contention:
        print(contention.text())
        measure(args)


def measure(args: argparse.Namespace) -> None:
    env = dict(os.environ)
    env.pop("RERUN", None)
    with tempfile.TemporaryDirectory() as tmp:
        forcerl("train", THESIS, "-q", "--trace-episodes", "last", cwd=tmp)  # compile all
        variants = {"no trace": ["--no-trace"], "default trace": [],
                    "--rerun-save": ["--no-trace", "--rerun-save", "t.rrd"]}
        times: dict[str, list[float]] = {k: [] for k in variants}
        loads = []
        for _ in range(args.repeats):  # interleaved, so load changes hit every variant
            loads.append(sustained.load())
            for name, extra in variants.items():
                times[name].append(forcerl("train", THESIS, "-q", *extra, cwd=tmp, env=env)[0])
        base = statistics.median(times["no trace"])
        print(f"forcerl train experiments/thesis.yaml (1000 episodes), wall time "
              f"(load {min(loads):.1f}-{max(loads):.1f}):")
        for name, t in times.items():
            med = statistics.median(t)
            print(f"  {name:14s} median {med:.2f} s, worst {max(t):.2f} s, "
                  f"overhead {100 * (med / base - 1):+.0f} % (median vs median)")

        _, out = forcerl("train", THESIS, "-q", "--json", "--no-trace", cwd=tmp)
        run = json.loads(out)["run_dir"]
        from forcerl_cli.evaluation.protocol import evaluate, parse_policy
        from forcerl_cli.learners.qtable import load_run

        cfg, agent, _ = load_run(Path(tmp) / run)
        def starts(n: int) -> int:
            for _ in range(n):
                evaluate(cfg, parse_policy("greedy", 37), guide=agent.guide, n_starts=200)
            return 200 * n

        fig = sustained.measure({"evaluate": starts}, args.seconds, args.repeats)["evaluate"]
        print(f"evaluate, starts x 6 s per second (in process, 200 a call): median "
              f"{fig.median:,.0f}, worst {fig.worst:,.0f} ({fig.load_text()}); 200 starts take "
              f"{200 / fig.median:.3f} s")

        forcerl("evaluate", run, "--starts", "167", "--trace", "all", "--name", "big", cwd=tmp)
        trace = Path(tmp) / run / "eval" / "big" / "eval.mcap"
        size = trace.stat().st_size / 1e6
        secs, loads = sustained.timed_repeats(
            lambda: forcerl("replay", str(trace), "--rrd", "big.rrd", cwd=tmp), args.repeats)
        print(f"forcerl replay of eval.mcap with 1,002,000 samples ({size:.0f} MB), wall, "
              f"process start included: {sustained.seconds_text(secs, loads)}")


if __name__ == "__main__":
    main()
