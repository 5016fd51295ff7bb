"""The learners side by side on a spatial experiment, each trained through the CLI.

Every learner is ``forcerl train EXPERIMENT learning.algorithm=ALGO`` (with
``control.actions`` set for it) on each seed, with the greedy evaluation during training
every ``--eval-every`` episodes on ``--eval-starts`` starts (``evaluations.csv``: success
against env steps and wall time), then ``forcerl evaluate RUN --starts N`` on the
experiment's evaluation starts (``evaluation.seed``, the same for every learner).  The SB3
agents keep SB3's own defaults (an experiment in space: ``sb3_params.SPATIAL_DEFAULTS``);
``--set`` adds overrides for every learner.

A learner is ``ALGO`` or ``ALGO:ACTIONS`` (``discrete`` or ``continuous``); the table
(``q_learning``) and DQN act on discrete directions, SAC and TD3 on continuous forces,
PPO and A2C on either (default: discrete).

**Budgets.** The CLI's budget is in episodes (``-n``; an SB3 agent's ``learn`` is stopped
after that many episodes), and an episode ends early on success, so the same episodes are
fewer env steps for a learner that succeeds.  ``--env-steps B`` gives every learner the
same budget in env steps instead: ``forcerl train -n B // T`` (T = ``episodes.steps``, so
at most B steps), then ``forcerl resume`` with 90 % of the episodes the last session's mean
episode length says are left, until fewer than T steps are left; every run ends within
one episode of B (a drop in success can overshoot it by a little, and the table, which
steps 16 episodes together and counts the steps of those still running, by up to 15
partial episodes: each row says its env steps).  A table's resume is the same as one
longer run; an SB3 agent's is not quite (``learn`` restarts: the envs are reset and PPO's
unfinished rollout is dropped), and each session ends with an evaluation, an extra point
on the curve.  ``--eval-every 0`` (the
default with ``--env-steps``) evaluates about every tenth of the budget,
``B // T // 10`` episodes.

    python benchmarks/spatial_learners.py --learners q_learning,sac,td3,ppo --seeds 0,1 \\
        --episodes 2000 --eval-every 250
    python benchmarks/spatial_learners.py --learners q_learning,ppo,sac --seeds 20,21 \\
        --table-seeds 20,21,22,23,24 --env-steps 12000 --final-starts 200 \\
        --set evaluation.seed=4242
    python benchmarks/spatial_learners.py --experiment panda-surface --learners sac \\
        --seeds 10,11,12 --episodes 1000

The table: per learner and seed, the greedy success at each evaluation point (its env
steps), the final success on the full evaluation starts, the episodes and env steps
trained, and the episodes, env steps and training seconds at which the in-training
evaluation first reached 50 / 80 / 95 %; then each learner's mean and worst seed.
``--json FILE`` writes the rows.  Wall times taken while other jobs share the machine say
so in the output's first line (``--note``).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
"""the checkout this script belongs to: its forcerl_cli runs, in this process and the CLI's"""
THRESHOLDS = (0.5, 0.8, 0.95)
DEFAULT_ACTIONS = {"q_learning": "discrete", "dqn": "discrete", "ppo": "discrete",
                   "a2c": "discrete", "sac": "continuous", "td3": "continuous"}


def forcerl(*args: Any) -> dict[str, Any]:
    """Run the CLI with ``--json``; its summary, or exit with its error line."""
    cmd = [sys.executable, "-m", "forcerl_cli", *map(str, args), "--json"]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(
        [str(ROOT), *filter(None, [os.environ.get("PYTHONPATH")])])}
    res = subprocess.run(cmd, capture_output=True, text=True, env=env)
    if res.returncode != 0:
        sys.exit(f"{' '.join(cmd)}: {res.stderr.strip().splitlines()[-1:]}")
    return json.loads(res.stdout)


def commit() -> str:
    """The repository's HEAD, with ``+changes`` when its tracked files differ from it."""
    def git(*a: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run(["git", *a], capture_output=True, text=True,
                              cwd=Path(__file__).parent)

    head = git("rev-parse", "--short", "HEAD").stdout.strip() or "unknown"
    return head + ("+changes" if git("diff", "--quiet", "HEAD").returncode else "")


def learner(spec: str) -> tuple[str, str]:
    algo, _, actions = spec.partition(":")
    if algo not in DEFAULT_ACTIONS or actions not in ("", "discrete", "continuous"):
        sys.exit(f"--learners {spec!r}: ALGO[:discrete|:continuous], ALGO one of "
                 f"{', '.join(DEFAULT_ACTIONS)}")
    return algo, actions or DEFAULT_ACTIONS[algo]


def first_reach(ev: dict[str, Any], threshold: float
                ) -> tuple[int | None, int | None, float | None]:
    """(episodes, env steps, wall seconds) of the first evaluation at or above ``threshold``."""
    for rate, episode, steps, secs in zip(ev["success_rate"], ev["episode"], ev["env_steps"],
                                          ev["wall_seconds"], strict=True):
        if rate >= threshold - 1e-12:
            return int(episode), int(steps), float(secs)
    return None, None, None


def train_to_budget(run_args: list[Any], budget: int | None, episodes: int, horizon: int,
                    evals: list[Any]) -> dict[str, Any]:
    """``forcerl train`` for ``episodes`` episodes, or with an env-step ``budget``: ``budget //
    horizon`` episodes, then resumes until fewer than ``horizon`` steps are left."""
    if budget is None:
        return forcerl("train", *run_args, "-n", episodes, *evals)
    s = forcerl("train", *run_args, "-n", max(1, budget // horizon), *evals)
    mean_length = s["env_steps"] / max(1, s["episodes_done"])
    for _ in range(12):  # each round leaves about a tenth: a few rounds reach the budget
        left = budget - int(s["env_steps"])
        if left < horizon:
            break
        prev = s
        s = forcerl("resume", s["run_dir"], "-n", max(1, int(0.9 * left / mean_length)),
                    *evals)
        # this session's mean: the learner's episodes now, not its first ones
        mean_length = ((s["env_steps"] - prev["env_steps"])
                       / max(1, s["episodes_done"] - prev["episodes_done"]))
    return s


def measure(experiment: str, spec: str, seed: int, args: argparse.Namespace
            ) -> dict[str, Any]:
    from forcerl_cli import load_experiment
    from forcerl_cli.runs.evaluations import read_evaluations

    algo, actions = learner(spec)
    code = commit()  # what the run trains with (the physics may change between runs)
    runs = Path(args.runs_dir) / f"{experiment}-{algo}-{actions}"
    overrides = [f"learning.algorithm={algo}", f"control.actions={actions}", *args.set]
    horizon = load_experiment(experiment, overrides).episodes.steps
    every = args.eval_every or (max(1, args.env_steps // horizon // 10) if args.env_steps
                                else 0)
    evals = ["--eval-every", every, "--eval-starts", args.eval_starts, "-q", "--no-trace"]
    s = train_to_budget([experiment, *overrides, "--seed", seed, "--runs-dir", runs],
                        args.env_steps, args.episodes, horizon, evals)
    run = Path(s["run_dir"])
    ev = read_evaluations(run)
    final = forcerl("evaluate", run, "--starts", args.final_starts)
    row: dict[str, Any] = {
        "experiment": experiment, "learner": f"{algo}:{actions}", "seed": seed,
        "budget_env_steps": args.env_steps,
        "episodes": int(s["episodes_done"]), "env_steps": int(s["env_steps"]),
        "train_seconds": float(s.get("train_seconds", 0.0)),
        "curve": [(int(n), float(r)) for n, r in zip(ev["env_steps"], ev["success_rate"],
                                                     strict=True)],
        "final": float(final["success_rate"]), "final_starts": int(final["n_starts"]),
        "run_dir": str(run), "commit": code}
    for t in THRESHOLDS:
        pct = round(t * 100)
        row[f"episodes_{pct}"], row[f"steps_{pct}"], row[f"seconds_{pct}"] = first_reach(ev, t)
    print(json.dumps(row), file=sys.stderr, flush=True)
    return row


def _reach(row: dict[str, Any], t: float) -> str:
    pct = round(t * 100)
    n, secs = row[f"steps_{pct}"], row[f"seconds_{pct}"]
    return "-" if n is None else f"{row.get(f'episodes_{pct}', '?')} / {n:,} / {secs:.0f} s"


def table(rows: list[dict[str, Any]]) -> str:
    head = ("| learner | seed | commit | greedy success during training (env steps: rate) "
            "| episodes / env steps / training s | final | "
            + " | ".join(f"to {round(t * 100)} % (episodes / steps / s)" for t in THRESHOLDS)
            + " |")
    out = [head, "|" + "---|" * (6 + len(THRESHOLDS))]
    for r in rows:
        curve = ", ".join(f"{n:,}: {rate:.2f}" for n, rate in r["curve"])
        out.append(f"| {r['learner']} | {r['seed']} | {r.get('commit', '?')} | {curve} | "
                   f"{r['episodes']:,} / {r['env_steps']:,} / {r['train_seconds']:.0f} s | "
                   f"{r['final']:.1%} | "
                   + " | ".join(_reach(r, t) for t in THRESHOLDS) + " |")
    for name in dict.fromkeys(r["learner"] for r in rows):
        mine = [r for r in rows if r["learner"] == name]
        finals = [r["final"] for r in mine]
        out.append(f"| {name} | mean of {len(mine)} | | | | {sum(finals) / len(finals):.1%} "
                   f"(worst {min(finals):.1%}, seed {mine[finals.index(min(finals))]['seed']})"
                   " |" + " |" * len(THRESHOLDS))
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--experiment", default="panda")
    ap.add_argument("--learners", default="q_learning,sac,td3,ppo")
    ap.add_argument("--seeds", default="0,1")
    ap.add_argument("--table-seeds", default=None,
                    help="the table's (q_learning's) seeds, if not --seeds: it is cheap")
    ap.add_argument("--seed-major", action="store_true",
                    help="the table's seeds first, then every other learner's first seed, "
                    "then every second seed, ...")
    ap.add_argument("--episodes", type=int, default=1000)
    ap.add_argument("--env-steps", type=int, default=None,
                    help="the same budget in env steps for every learner (else --episodes)")
    ap.add_argument("--eval-every", type=int, default=None,
                    help="episodes between evaluations (default: 100; with --env-steps, "
                    "about a tenth of the budget)")
    ap.add_argument("--eval-starts", type=int, default=20)
    ap.add_argument("--final-starts", type=int, default=100)
    ap.add_argument("--set", nargs="*", default=[], help="key=value for every learner")
    ap.add_argument("--runs-dir", default="runs/spatial-learners")
    ap.add_argument("--note", default="", help="printed first, e.g. 'machine shared'")
    ap.add_argument("--json", type=Path)
    args = ap.parse_args(argv)
    sys.path.insert(0, str(ROOT))  # this checkout's forcerl_cli, as the CLI runs get
    if args.env_steps is not None and args.env_steps < 1:
        ap.error(f"--env-steps {args.env_steps}: must be >= 1")
    if args.eval_every is None and args.env_steps is None:
        args.eval_every = 100
    def seeds(spec: str) -> list[int]:
        mine = args.table_seeds if learner(spec)[0] == "q_learning" else None
        return [int(seed) for seed in (mine or args.seeds).split(",")]

    # (the k-th seed of its learner, spec, seed): seed-major sorts on k, stably
    cells = [(k, spec, seed) for spec in args.learners.split(",")
             for k, seed in enumerate(seeds(spec))]
    if args.seed_major:  # the cheap table's seeds, then every other learner's first seed,
        # then every second seed, ...
        cells.sort(key=lambda cell: 0 if learner(cell[1])[0] == "q_learning" else cell[0])
    rows = [measure(args.experiment, spec, seed, args) for _, spec, seed in cells]
    if args.note:
        print(args.note)
    print(table(rows))
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
