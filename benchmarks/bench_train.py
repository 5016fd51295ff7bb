"""Training speed: ns per simulated substep, episodes per second, end-to-end wall times.

    python benchmarks/bench_train.py [--repeats 5] [--skip-cold]

Prints, for experiments/thesis.yaml (1000 episodes, about 3 million substeps):
the training loop alone (best and median of the repeats, in wall time and in CPU time of
this process, which a busy machine disturbs less), `forcerl train` end to end with the
compiled code cached, the first, compiling run (numba cache in an empty temporary folder,
NUMBA_CACHE_DIR) and what compiling adds to it, and the peak memory of a few episodes with
the 4-D table (25^4 x 37).
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
THESIS = ROOT / "experiments" / "thesis.yaml"


def loop_figures(repeats: int) -> None:
    from forcerl_cli import load_experiment
    from forcerl_cli.rl.learning import AgentState, train

    cfg = load_experiment(THESIS)
    list(train(cfg, AgentState.new(cfg), 1))  # compile / load the cache
    ns, cpu, eps = [], [], []
    for _ in range(repeats):
        agent = AgentState.new(cfg)
        c0 = time.process_time()
        seconds = sum(c.seconds for c in train(cfg, agent, 1000))
        cpu.append(1e9 * (time.process_time() - c0) / agent.substeps)
        ns.append(1e9 * seconds / agent.substeps)
        eps.append(1000 / seconds)
    print(f"training loop, thesis.yaml, 1000 episodes, {agent.substeps:,} substeps:")
    print(f"  ns per substep: best {min(ns):.1f}, median {statistics.median(ns):.1f}")
    print(f"  CPU ns per substep: best {min(cpu):.1f}, median {statistics.median(cpu):.1f}")
    print(f"  episodes per s: best {max(eps):,.0f}, median {statistics.median(eps):,.0f}")


def cli_seconds(env: dict[str, str], cwd: str) -> float:
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "forcerl_cli", "train", str(THESIS), "--quiet"],
                   check=True, env=env, cwd=cwd, stdout=subprocess.DEVNULL)
    return time.perf_counter() - t0


def end_to_end(repeats: int, cold: bool) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        env = dict(os.environ)
        first = None
        if cold:
            env["NUMBA_CACHE_DIR"] = str(Path(tmp) / "numba-cache")
            first = cli_seconds(env, tmp)
            print(f"forcerl train thesis.yaml, first (compiling) run: {first:.2f} s")
        times = [cli_seconds(env, tmp) for _ in range(repeats)]
        print(f"forcerl train thesis.yaml, cached: best {min(times):.2f} s, "
              f"median {statistics.median(times):.2f} s")
        if first is not None:
            print(f"  compiling adds {first - min(times):.2f} s to the first run "
                  "(target: first run <= 8 s)")


def four_d_memory() -> None:
    from forcerl_cli import load_experiment
    from forcerl_cli.rl.learning import AgentState, train

    cfg = load_experiment(THESIS, ["learning.velocity_bins=25"])
    agent = AgentState.new(cfg)
    t0 = time.perf_counter()
    for _ in train(cfg, agent, 100):
        pass
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"4-D table {cfg.table_shape}: 100 episodes in {time.perf_counter() - t0:.2f} s, "
          f"peak RSS {peak:.0f} MiB")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--skip-cold", action="store_true", help="skip the compiling run")
    args = ap.parse_args()
    loop_figures(args.repeats)
    end_to_end(args.repeats, cold=not args.skip_cold)
    four_d_memory()


if __name__ == "__main__":
    main()
