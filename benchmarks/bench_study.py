"""Overhead of ``forcerl study``: wall time against the cells' own work.

Runs ``forcerl study fast --seeds 0-9`` end to end (a fresh interpreter each time, kernels
cached) and reports the wall time against ideal = (sum over cells of training + evaluation
time) / cores, the target being <= 1.3 x ideal (docs/speed.md, "`forcerl study`"); then the same
study through the library alone (``study_cells.run_cells_local`` called in a fresh
interpreter, without the CLI), which shows what the command adds.
Every figure is the median of ``--repeat`` runs (at least 5; the worst beside it), each run
a whole command, with the 1-minute load average over the runs: on a shared machine every
figure stretches.  ``--contention`` runs it all while a busy process holds one CPU.

    python benchmarks/bench_study.py [--repeat 5] [--seeds 0-9] [--entries fast ...] [--floor]
    python benchmarks/bench_study.py --entries fast fast:learning.success_bonus=10 \
        fast:learning.epsilon_min=0.1 --skip-library     # 30 cells: the fixed costs amortised

The fixed costs of one command weigh less the more cells a study has, so the ratio falls with
its size.  ``--floor`` measures them in fresh interpreters (median of ``--repeat``): the command
up to its first check (interpreter, CLI imports, argument parsing: ``study`` of a missing
file); numba's start-up with the cached kernels loaded (the warm-up the pool forks after,
timed in its process); the rest outside the pool (entries, table, figure and exit: the wall
time less the pool part and the start).  With them it prints the lowest ratio a study of this
size could reach if its cells were packed onto the cores at exactly their work, the number
of such cells from which the target can hold, and the ratio if numba's start-up could
overlap the command's own start entirely.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import sustained

ROOT = Path(__file__).resolve().parents[1]
LIBRARY = """
import sys, json
from pathlib import Path
from forcerl_cli.experiments.study import parse_entry
from forcerl_cli.experiments.study_cells import run_cells_local
from forcerl_cli.runs.groups import parse_seeds
folder, rows = run_cells_local([parse_entry('fast')], parse_seeds(sys.argv[1]), Path(sys.argv[2]))
print(json.dumps({'study': str(folder), 'rows': rows}))
"""


def once(cmd: list[str], cwd: Path) -> tuple[float, dict]:
    env = dict(os.environ, PYTHONPATH=str(ROOT), RERUN="off")
    t0 = time.perf_counter()
    out = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, check=True)
    wall = time.perf_counter() - t0
    return wall, json.loads(out.stdout.strip().splitlines()[-1])


def median_of(cmd: list[str], cwd: Path, repeat: int, ok: tuple[int, ...] = (0,)) -> float:
    env = dict(os.environ, PYTHONPATH=str(ROOT), RERUN="off")
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        rc = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True).returncode
        times.append(time.perf_counter() - t0)
        if rc not in ok:
            raise SystemExit(f"{' '.join(cmd)}: exit {rc}")
    return statistics.median(times)


def fixed_costs(cwd: Path, repeat: int) -> tuple[float, float]:
    """(the command up to its first check, numba's start-up with the kernels loaded)."""
    py = sys.executable
    start = median_of([py, "-m", "forcerl_cli", "study", "no-such-file.yaml", "--seeds", "0-9"],
                      cwd, repeat, ok=(2,))
    env = dict(os.environ, PYTHONPATH=str(ROOT), RERUN="off")
    warm = statistics.median(float(subprocess.run(
        [py, "-c", "import time; from forcerl_cli.experiments import study_cells as s; "
         "t = time.perf_counter(); s._warm_kernels(); print(time.perf_counter() - t)"],
        cwd=cwd, env=env, capture_output=True, text=True, check=True).stdout)
        for _ in range(repeat))
    return start, warm


def cell_seconds(study: dict) -> tuple[float, float]:
    """Sum over cells of training + final evaluation seconds (from the runs' own timings),
    and separately the greedy evaluation during training (run.json's ``eval_seconds``: the
    20 points of the curves and the episodes to 50/80/95 %, also the cells' work)."""
    total = during = 0.0
    for row in study["rows"]:
        for run in Path(row["group"]).glob("s*"):
            info = json.loads((run / "run.json").read_text())
            total += info["train_seconds"]
            during += info.get("eval_seconds", 0.0)
        total += row.get("eval_seconds_per_seed", 0.0) * len(row["seeds"])
    return total, during


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=sustained.MIN_REPEATS)
    ap.add_argument("--seeds", default="0-9")
    ap.add_argument("--entries", nargs="+", default=["fast"],
                    help="study entries (default: fast)")
    ap.add_argument("--skip-library", action="store_true",
                    help="skip the study through the library alone")
    ap.add_argument("--floor", action="store_true",
                    help="also measure the fixed costs and the lowest reachable ratio")
    ap.add_argument("--contention", action="store_true",
                    help="a busy process holds one CPU (pinned to it) for the whole run")
    args = ap.parse_args()
    if args.repeat < sustained.MIN_REPEATS:
        ap.error(f"--repeat {args.repeat}: must be >= {sustained.MIN_REPEATS} (a median)")
    with sustained.Contention(args.contention) as contention:
        print(contention.text())
        measure(args)


def measure(args: argparse.Namespace) -> None:
    cores = os.cpu_count() or 1
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        new = [sys.executable, "-m", "forcerl_cli", "study", *args.entries, "--seeds", args.seeds,
               "--json", "--runs-dir", str(tmp / "runs")]
        once(new, tmp)  # warm the kernel cache
        runs, loads = [], []
        for _ in range(args.repeat):
            loads.append(sustained.load())
            wall, study = once(new, tmp)
            work, during = cell_seconds(study)
            runs.append((wall, work, during, study["rows"][0]["wall_seconds"]))
        runs.sort(key=lambda r: r[0])
        wall, work, during, inner = runs[len(runs) // 2]  # the median run by wall time
        print(f"load average {min(loads):.2f}-{max(loads):.2f} on {cores} cores")
        print(f"forcerl study {' '.join(args.entries)} --seeds {args.seeds}: "
              f"wall {wall:.2f} s (median of {args.repeat}, worst {runs[-1][0]:.2f} s), "
              f"pool part {inner:.2f} s; cells' train+eval {work:.2f} s, "
              f"ideal {work / cores:.2f} s; wall / ideal = {wall / (work / cores):.2f} "
              f"(pool part / ideal = {inner / (work / cores):.2f}; target <= 1.3)")
        full = work + during
        print(f"  with the evaluation during training ({during:.2f} s, the curves' 20 points) "
              f"counted as work: {full:.2f} s, ideal {full / cores:.2f} s; wall / ideal = "
              f"{wall / (full / cores):.2f} (pool part / ideal = {inner / (full / cores):.2f})")
        if args.floor:
            start, numba = fixed_costs(tmp, args.repeat)
            after = max(0.0, wall - inner - start)
            fixed = start + numba + after
            n_cells = sum(len(r["seeds"]) for r in study["rows"])
            ideal = full / cores
            print(f"  fixed costs: command up to its first check {start:.2f} s, numba start-up "
                  f"and kernel loading {numba:.2f} s, the rest outside the pool (entries, table, "
                  f"figure, exit) {after:.2f} s: "
                  f"{fixed:.2f} s; the cells' part {inner - numba:.2f} s = "
                  f"{(inner - numba) / ideal:.2f} x ideal")
            print(f"  lowest reachable with cells packed at exactly their work: "
                  f"{(ideal + fixed) / ideal:.2f} x (1.3 x allows {0.3 * ideal:.2f} s of fixed "
                  f"cost here); the target can hold from "
                  f"{math.ceil(n_cells * fixed / (0.3 * ideal))} such cells")
            overlapped = max(start, numba) + after
            print(f"  even with numba's start-up wholly overlapping the command's own (a warm-up "
                  f"process started before the arguments are parsed): "
                  f"{(ideal + overlapped) / ideal:.2f} x")
        if args.skip_library or args.entries != ["fast"]:
            return
        lib = [sys.executable, "-c", LIBRARY, args.seeds, str(tmp / "lib")]
        lib_wall = statistics.median(once(lib, tmp)[0] for _ in range(args.repeat))
        print(f"the library alone (run_cells_local, no CLI): wall {lib_wall:.2f} s (median)")


if __name__ == "__main__":
    main()
