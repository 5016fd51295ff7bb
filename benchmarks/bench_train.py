"""Training speed: ns per simulated substep, episodes per second, end-to-end wall times.

    python benchmarks/bench_train.py [--seconds 1] [--repeats 5] [--contention] [--skip-cold]

Prints, for experiments/thesis.yaml (1000 episodes, about 3 million substeps):
the training loop alone (sustained, ``sustained.py``: the median and the worst of
``--repeats`` windows of at least ``--seconds`` each, every window whole 1000-episode runs
from a fresh table, in wall time and in CPU time of this process, which a busy machine
disturbs less), `forcerl train` end to end with the compiled code cached (median and worst of
the repeats), the first, compiling run (numba cache in an empty temporary folder each time,
NUMBA_CACHE_DIR; median of the repeats) and what compiling adds to it, and the peak memory
of a few episodes with the 4-D table (25^4 x 37).  The 1-minute load average is printed
beside each figure.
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

import sustained

ROOT = Path(__file__).resolve().parents[1]
THESIS = ROOT / "experiments" / "thesis.yaml"


def loop_figures(seconds: float, repeats: int) -> None:
    from forcerl_cli import load_experiment
    from forcerl_cli.rl.learning import AgentState, train

    cfg = load_experiment(THESIS)
    list(train(cfg, AgentState.new(cfg), 1))  # compile / load the cache
    ns, cpu, eps, loads = [], [], [], []
    for _ in range(repeats):
        loads.append(sustained.load())
        spent = cpu_spent = 0.0
        substeps = episodes = 0
        while spent < seconds:  # whole runs of 1000 episodes, fresh tables, >= seconds
            agent = AgentState.new(cfg)
            c0 = time.process_time()
            spent += sum(c.seconds for c in train(cfg, agent, 1000))
            cpu_spent += time.process_time() - c0
            substeps += agent.substeps
            episodes += 1000
        ns.append(1e9 * spent / substeps)
        cpu.append(1e9 * cpu_spent / substeps)
        eps.append(episodes / spent)
    load = f"load {min(loads):.1f}-{max(loads):.1f}"
    print(f"training loop, thesis.yaml, 1000 episodes, {agent.substeps:,} substeps, "
          f"median of {repeats} windows >= {seconds:g} s:")
    print(f"  ns per substep: median {statistics.median(ns):.1f}, worst {max(ns):.1f} ({load})")
    print(f"  CPU ns per substep: median {statistics.median(cpu):.1f}, worst {max(cpu):.1f}")
    print(f"  episodes per s: median {statistics.median(eps):,.0f}, worst {min(eps):,.0f}")


def cli_seconds(env: dict[str, str], cwd: str) -> float:
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "forcerl_cli", "train", str(THESIS), "--quiet"],
                   check=True, env=env, cwd=cwd, stdout=subprocess.DEVNULL)
    return time.perf_counter() - t0


def end_to_end(repeats: int, cold: bool) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        env = dict(os.environ)
        firsts: list[float] = []
        if cold:
            for i in range(repeats):  # an empty numba cache each time
                env["NUMBA_CACHE_DIR"] = str(Path(tmp) / f"numba-cache-{i}")
                firsts.append(cli_seconds(env, tmp))
        times, loads = sustained.timed_repeats(lambda: cli_seconds(env, tmp), repeats)
        print(f"forcerl train thesis.yaml, cached: {sustained.seconds_text(times, loads)}")
        if firsts:
            first = statistics.median(firsts)
            print(f"forcerl train thesis.yaml, first (compiling) run: median {first:.2f} s, "
                  f"worst {max(firsts):.2f} s (n={repeats})")
            print(f"  compiling adds {first - statistics.median(times):.2f} s to the first run "
                  "(median vs median; target: first run <= 8 s)")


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
    sustained.add_arguments(ap)
    ap.add_argument("--skip-cold", action="store_true", help="skip the compiling runs")
    args = ap.parse_args()
    sustained.check_arguments(ap, args)
    with sustained.Contention(args.contention) as contention:
        print(contention.text())
        loop_figures(args.seconds, args.repeats)
        end_to_end(args.repeats, cold=not args.skip_cold)
        four_d_memory()


if __name__ == "__main__":
    main()
