"""One command for the README's result table: every figure of its tabular rows, re-measured.

Each claim trains its experiment on seeds that were never used to choose its settings and
tests every seed's greedy policy on evaluation starts that were never used either (its own
``evaluation.seed``), through the CLI a user runs:

1. ``forcerl study ENTRY --seeds SEEDS --json`` trains one run per seed and evaluates it;
2. ``forcerl evaluate GROUP --baselines --json`` adds always pushing +x (``constant:0``) on
   the same starts.

It prints the table in Markdown: mean greedy success over the seeds with its 95 %
t-interval, the worst seed, the +x baseline, and the seeds and starts used; then the command
lines it ran.  Usage (from the repository root; the full run takes a few minutes on 2 cores)::

    python benchmarks/claims.py                   # every claim, the README's figures
    python benchmarks/claims.py --only fast-300   # one row
    python benchmarks/claims.py --quick           # a smoke run: tiny budgets, not a claim
    python benchmarks/claims.py --json            # the rows as one JSON object

``--runs-dir DIR`` keeps the run folders (default: a temporary folder, removed after).
The rows of the robust preset, the SB3 learners and the speed figures come from their own
scripts (``benchmarks/``), named in the README beside their tables.
"""

from __future__ import annotations

import argparse
import json
import shlex
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent

HELD_OUT_EVAL_SEED = 61061
"""the evaluation starts of every claim without its own: a seed no setting was chosen on
(the presets were tuned on the default ``evaluation.seed``, 20250401, and sweeps checked on
777)"""

FAST_300_EVAL_SEED = 90909
"""fast-300's evaluation starts: its settings were chosen on seeds 500-519 with the starts
of ``HELD_OUT_EVAL_SEED``, on 600-619 with those of 73073 (and on 0-119, 500-519 and 600-619
with the default starts), so its claim needs others"""


@dataclass(frozen=True)
class Claim:
    """One row of the README's table."""

    key: str
    label: str
    experiment: str
    seeds: str
    """training seeds, disjoint from those its settings were chosen on"""
    chosen_on: str
    """the seeds its settings were chosen on (said in the table)"""
    eval_seed: int | None = None
    """its own evaluation starts, when the shared ones (``HELD_OUT_EVAL_SEED``) were spent
    on choosing its settings; None: the shared ones (or ``--eval-seed``)"""

    def starts_seed(self, asked: int | None) -> int:
        """The ``evaluation.seed`` it is measured on: ``asked`` (``--eval-seed``) if given,
        else its own or the shared one."""
        if asked is not None:
            return asked
        return HELD_OUT_EVAL_SEED if self.eval_seed is None else self.eval_seed

    def entry(self, eval_seed: int) -> str:
        return f"{self.experiment}:evaluation.seed={eval_seed}"


CLAIMS = (
    Claim("thesis", "`thesis` (as written)", "thesis", "500-509",
          "none, the thesis's values"),
    Claim("recommended", "`recommended` (the thesis task, its gaps fixed)", "recommended",
          "500-509", "0-9"),
    Claim("fast", "`fast` (beyond the thesis)", "fast", "500-509", "0-9"),
    Claim("fast-300", "`experiments/fast-300.yaml` (`fast` tuned for 300 episodes)",
          "experiments/fast-300.yaml", "800-819", "0-119,500-519,600-619", FAST_300_EVAL_SEED),
)
"""the rows this script measures; the robust, SB3 and speed rows have their own scripts"""

QUICK = {"seeds": "500-501", "episodes": 20, "starts": 10}
"""``--quick``: two seeds, 20 episodes, 10 starts (a smoke run of the same commands)"""


def forcerl(*args: str) -> list[str]:
    return [sys.executable, "-m", "forcerl_cli", *args]


def run_json(cmd: list[str], log: list[str]) -> dict[str, Any]:
    """Run one forcerl command, record it, return its ``--json`` object (exit on failure)."""
    log.append(shlex.join(["forcerl", *cmd[3:]]))
    res = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, check=False)
    if res.returncode != 0:
        last = (res.stderr.strip().splitlines() or [""])[-1]
        sys.exit(f"claims: forcerl {shlex.join(cmd[3:])} failed (exit {res.returncode}): "
                 f"{last}")
    return json.loads(res.stdout)


def measure(claim: Claim, runs_dir: Path, eval_seed: int, quick: bool,
            log: list[str]) -> dict[str, Any]:
    """Train, evaluate and baseline one claim; the row's figures."""
    seeds = QUICK["seeds"] if quick else claim.seeds
    budget = ["-n", str(QUICK["episodes"]), "--starts", str(QUICK["starts"])] if quick else []
    t0 = time.perf_counter()
    study = run_json(forcerl("study", claim.entry(eval_seed), "--seeds", seeds, "--json",
                             "--runs-dir", str(runs_dir), *budget), log)
    row = study["rows"][0]
    starts = ["--starts", str(QUICK["starts"])] if quick else []
    ev = run_json(forcerl("evaluate", row["group"], "--baselines", "--json", *starts), log)
    if abs(ev["mean_success_rate"] - row["success_mean"]) > 1e-12:  # one protocol, twice
        sys.exit(f"claims: {claim.key}: the study's mean {row['success_mean']} and the "
                 f"evaluation's {ev['mean_success_rate']} disagree")
    plus_x = next(b for b in ev["baselines"] if b["policy"] == "constant:0")
    per_seed = row["success_per_seed"]
    return {"key": claim.key, "label": claim.label, "seeds": seeds,
            "chosen_on": claim.chosen_on, "eval_seed": eval_seed,
            "episodes": row["episodes"], "n_starts": row["n_starts"],
            "success_mean": row["success_mean"], "success_ci95": row["success_ci95"],
            "success_per_seed": per_seed, "worst_seed": min(per_seed),
            "worst_seed_id": row["seeds"][per_seed.index(min(per_seed))],
            "plus_x": plus_x["success_rate"], "train_seconds_per_seed":
                row["train_seconds_per_seed"], "env_steps_per_seed": row["env_steps_per_seed"],
            "wall_seconds": time.perf_counter() - t0}


def pct(x: float) -> str:
    return f"{100 * x:.1f} %"


def table(rows: list[dict[str, Any]]) -> str:
    """The README's table in Markdown."""
    lines = ["| preset | episodes | success, mean (95 % interval) | worst seed | "
             "always +x | training seeds (settings chosen on) |",
             "|---|---|---|---|---|---|"]
    for r in rows:
        lo, hi = r["success_ci95"]
        lines.append(
            f"| {r['label']} | {r['episodes']:,} | {pct(r['success_mean'])} "
            f"({100 * lo:.1f}-{100 * hi:.1f}) | {pct(r['worst_seed'])} (seed "
            f"{r['worst_seed_id']}) | {pct(r['plus_x'])} | {r['seeds']} ({r['chosen_on']}) |")
    starts = sorted({(r["n_starts"], r["eval_seed"]) for r in rows})
    lines.append("")
    lines.append("Greedy policy; " + "; ".join(
        f"{n} test starts of evaluation.seed={s}" for n, s in starts) + ".")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--only", action="append", choices=[c.key for c in CLAIMS],
                    help="measure only this row (repeatable)")
    ap.add_argument("--quick", action="store_true",
                    help="a smoke run: 2 seeds, 20 episodes, 10 starts (not a claim)")
    ap.add_argument("--eval-seed", type=int,
                    help="the evaluation starts' seed of every row [default: each row's own, "
                    f"{HELD_OUT_EVAL_SEED} for most]")
    ap.add_argument("--runs-dir", type=Path, help="keep the run folders here")
    ap.add_argument("--json", action="store_true", help="print the rows as one JSON object")
    args = ap.parse_args(argv)
    claims = [c for c in CLAIMS if not args.only or c.key in args.only]
    log: list[str] = []
    with tempfile.TemporaryDirectory(prefix="forcerl-claims-") as tmp:
        runs_dir = args.runs_dir or Path(tmp)
        rows = [measure(c, runs_dir, c.starts_seed(args.eval_seed), args.quick, log)
                for c in claims]
    if args.json:
        print(json.dumps({"quick": args.quick, "rows": rows, "commands": log}, indent=1))
        return 0
    if args.quick:
        print("(--quick: tiny budgets, a smoke run, not the claims)")
    print(table(rows))
    print("\nCommands run:\n" + "\n".join(f"    {c}" for c in log))
    return 0


if __name__ == "__main__":
    sys.exit(main())
