"""Held-out check of a sweep's result: pick among the best trials on validation seeds, then
test the pick on seeds and evaluation starts that the sweep never saw.

1. the ``--top`` best complete trials of the study are retrained on the validation seeds
   (``--validate``, default 10-19; the sweep's evaluation starts; seeds the sweep scored on
   are refused, so a sweep on seeds 0-14 needs e.g. ``--validate 20-39``);
2. the best of them on validation (mean greedy success) is retrained on the test seeds
   (``--test``, default 100-109) and evaluated on other starts (``evaluation.seed`` =
   ``--eval-seed``, default 777) every ``--every`` episodes, which gives its episodes to
   95 % mean greedy success.

    python benchmarks/sweep_heldout.py fast-300 --storage sqlite:///runs/sweeps/fast-300/sweep.db
    python benchmarks/sweep_heldout.py fast-300-robust --validate 20-39 \
        --storage sqlite:///runs/sweeps/fast-300-robust/sweep.db
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import tempfile
import time
from pathlib import Path

from forcerl_cli.evaluation.stats import mean_t_interval
from forcerl_cli.experiments.cells import train_in_rungs
from forcerl_cli.experiments.sweep import ATTR, finished, load_study
from forcerl_cli.experiments.sweep_report import best_experiment, best_yaml
from forcerl_cli.runs.groups import parse_seeds


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("study")
    ap.add_argument("--storage", required=True)
    ap.add_argument("--top", type=int, default=5)
    ap.add_argument("--validate", default="10-19")
    ap.add_argument("--test", default="100-109")
    ap.add_argument("--eval-seed", type=int, default=777)
    ap.add_argument("--every", type=int, default=25)
    ap.add_argument("--out", type=Path, default=None, help="write the pick as an experiment")
    args = ap.parse_args()
    study = load_study(args.storage, args.study)
    scored = set(study.user_attrs.get(ATTR, {}).get("seeds", []))
    for flag, seeds in (("--validate", args.validate), ("--test", args.test)):
        if shared := scored & set(parse_seeds(seeds)):
            print(f"error: {flag} {seeds}: seeds {sorted(shared)} are the sweep's own (not "
                  "held out); pick others", file=sys.stderr)
            sys.exit(2)
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        picks = []
        print("| trial | sweep value | validation success (seeds "
              f"{args.validate}) | episodes |\n|---|---|---|---|")
        for t in finished(study)[: args.top]:
            cfg, _ = best_experiment(study, trial=t)
            r = train_in_rungs(cfg, parse_seeds(args.validate), Path(tmp) / f"v{t.number}")
            picks.append((r.mean_success, -t.number, t, cfg))
            print(f"| {t.number} | {t.value:.4f} | {r.mean_success:.1%} | "
                  f"{cfg.episodes.count} |")
        _, _, trial, cfg = max(picks, key=lambda p: (p[0], p[1]))
        test_cfg = dataclasses.replace(cfg, evaluation=dataclasses.replace(
            cfg.evaluation, seed=args.eval_seed))
        r = train_in_rungs(test_cfg, parse_seeds(args.test), Path(tmp) / "test",
                           rung=args.every, rung_starts=test_cfg.evaluation.starts)
        mean, lo, hi = mean_t_interval(r.success[-1])
        print(f"\npick: trial {trial.number} {trial.params}")
        print(f"test seeds {args.test}, evaluation.seed {args.eval_seed}, "
              f"{test_cfg.evaluation.starts} starts: {mean:.1%} (95 % t-interval "
              f"{max(0, lo):.1%}-{min(1, hi):.1%}) after {r.episodes[-1]} episodes; "
              f"per seed {', '.join(f'{x:.1%}' for x in r.success[-1])}")
        print("mean greedy success by episodes: " + ", ".join(
            f"{e}: {sum(s) / len(s):.1%}" for e, s in zip(r.episodes, r.success, strict=True)))
        print(f"episodes to 95 %: {r.episodes_to() or 'not reached'}; "
              f"wall {time.perf_counter() - t0:.0f} s")
        if args.out:
            args.out.write_text(best_yaml(study, cfg, trial))
            print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
