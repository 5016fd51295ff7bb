"""The robust preset's claim table: train a seed group, run the default robustness suite on
it, and print per condition the mean greedy success over the seeds and the worst seed.

    python benchmarks/robust_claim.py                       # the claim: robust, seeds 1100-1109
    python benchmarks/robust_claim.py --seeds 0-9 --eval-seed 1001 --starts 100 \
        episodes.count=36000                                # a tuning run, with an override
    python benchmarks/robust_claim.py --group runs/robust/<stamp>-seeds1100-1109  # no training

It runs two commands and prints them first, so each figure can be made by hand too:

    forcerl train EXPERIMENT --seeds SEEDS --runs-dir RUNS -q --no-trace --json \
        evaluation.seed=EVAL_SEED evaluation.starts=STARTS evaluation.eval_every=-1 [OVERRIDES]
    forcerl robustness GROUP --json [--suite SUITE]

The evaluation starts come from ``evaluation.seed`` in the trained runs' config (the claim's
default, 737373, was never used to choose settings; neither were the training seeds
1100-1109).  The table: one row per condition of the suite (nominal, each factor at each level,
each named combination, all at once), the mean over seeds, the worst seed and its success,
and whether the worst seed holds the bar (``--bar``, default 90 %).  Then the training cost:
episodes per run and the training loop's seconds per run (mean and largest), and the wall
time of the seed group.  Exit 0 when every condition's worst seed holds the bar, 1 when one
does not, 2 (one line on stderr) when a command or the suite file fails.
"""

from __future__ import annotations

import argparse
import json
import shlex
import subprocess
import sys
import time
from pathlib import Path


def run_json(cmd: list[str]) -> dict:
    """Run a forcerl command that prints one JSON object on stdout; its stderr passes through."""
    print("$", shlex.join(cmd), file=sys.stderr, flush=True)
    argv = [sys.executable, "-m", "forcerl_cli", *cmd[1:]]  # the forcerl of this Python
    proc = subprocess.run(argv, stdout=subprocess.PIPE, text=True)
    if proc.returncode != 0:  # its one-line error is on stderr already
        fail(f"`{shlex.join(cmd[:2])}` failed (exit {proc.returncode})")
    return json.loads(proc.stdout)


def fail(message: str) -> None:
    """One line on stderr and exit 2 (exit 1 means: the bar is not met)."""
    print(f"robust_claim: {message}", file=sys.stderr)
    sys.exit(2)


def train(args: argparse.Namespace) -> tuple[Path, dict]:
    cmd = ["forcerl", "train", args.experiment, "--seeds", args.seeds, "--runs-dir",
           str(args.runs_dir), "-q", "--no-trace", "--json",
           f"evaluation.seed={args.eval_seed}", f"evaluation.starts={args.starts}",
           "evaluation.eval_every=-1", *args.overrides]
    t0 = time.perf_counter()
    out = run_json(cmd)
    out["wall_seconds"] = time.perf_counter() - t0
    if out.get("status") != "completed":
        fail(f"the seed group did not complete: {out.get('status')}")
    return Path(out["group"]), out


def label(cond: dict) -> str:
    if cond["kind"] in ("nominal", "all"):
        return cond["kind"]
    if cond["kind"] == "combination":
        levels = ", ".join(f"{k} {v:g}" for k, v in cond["levels"].items())
        return f"{cond['factor']} ({levels})"
    return f"{cond['factor']} {cond['level']:g}"


def table(summary: dict, bar: float) -> tuple[list[str], list[tuple[float, str, int]]]:
    """Markdown rows, and (worst success, condition, seed) of every condition."""
    (col,) = summary["columns"]
    rows = ["| condition | mean of seeds [%] | worst seed [%] | worst >= bar |",
            "|---|---|---|---|"]
    worst = []
    for cond in col["conditions"]:
        w = cond["worst"]
        rows.append(f"| {label(cond)} | {100 * cond['success_rate']:.1f} | "
                    f"{100 * w['success_rate']:.1f} (seed {w['seed']}) | "
                    f"{'yes' if w['success_rate'] >= bar else '**no**'} |")
        worst.append((w["success_rate"], label(cond), w["seed"]))
    return rows, worst


def cost(group: Path, trained: dict | None) -> list[str]:
    runs = sorted(p for p in group.iterdir() if (p / "run.json").is_file())
    info = [json.loads((p / "run.json").read_text()) for p in runs]
    secs = [float(i.get("train_seconds", 0.0)) for i in info]
    eps = sorted({int(i.get("episodes_done", 0)) for i in info})
    out = [f"training: {len(runs)} runs of {'/'.join(map(str, eps))} episodes; training loop "
           f"{sum(secs) / len(secs):.1f} s per run on average, {max(secs):.1f} s at most"]
    if trained is not None:
        out.append(f"seed group wall time {trained['wall_seconds']:.0f} s (all cores)")
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("overrides", nargs="*", help="dotted overrides for training, e.g. "
                    "episodes.count=6000")
    ap.add_argument("--experiment", default="robust", help="preset name or YAML file")
    ap.add_argument("--seeds", default="1100-1109",
                    help="training seeds (held out: 1100-1109)")
    ap.add_argument("--eval-seed", type=int, default=737373,
                    help="evaluation.seed of the runs: the evaluation starts")
    ap.add_argument("--starts", type=int, default=200, help="evaluation.starts per condition")
    ap.add_argument("--runs-dir", type=Path, default=Path("runs"))
    ap.add_argument("--group", type=Path, help="an already trained seed group: skip training")
    ap.add_argument("--suite", help="suite file (default: the shipped default suite)")
    ap.add_argument("--bar", type=float, default=0.90, help="the worst seed's target")
    ap.add_argument("--json-out", type=Path, help="also write the suite's summary here")
    args = ap.parse_args()

    from forcerl_cli.errors import ConfigError
    from forcerl_cli.evaluation.robustness import load_suite

    try:  # a bad suite file fails before minutes of training, not after
        load_suite(args.suite)
    except ConfigError as e:
        fail(str(e))
    trained = None
    group = args.group
    if group is None:
        group, trained = train(args)
    cmd = ["forcerl", "robustness", str(group), "--json"]
    if args.suite:
        cmd += ["--suite", args.suite]
    summary = run_json(cmd)
    if args.json_out:
        args.json_out.write_text(json.dumps(summary, indent=1))
    rows, worst = table(summary, args.bar)
    print(f"{args.experiment}: seed group {group}")
    print("\n".join(rows))
    lowest = min(worst)
    print(f"worst of all: {100 * lowest[0]:.1f} % ({lowest[1]}, seed {lowest[2]}); "
          f"{sum(w[0] < args.bar for w in worst)} of {len(worst)} conditions below "
          f"{100 * args.bar:g} % on some seed")
    print("\n".join(cost(group, trained)))
    sys.exit(0 if lowest[0] >= args.bar else 1)


if __name__ == "__main__":
    main()
