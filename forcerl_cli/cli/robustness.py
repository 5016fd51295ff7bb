"""``forcerl robustness``: learned policies under a suite of perturbations."""

from __future__ import annotations

from pathlib import Path

import typer

from .common import TRUST_PICKLES, emit_json, finite, plain_path, user_errors


@user_errors
def robustness(
    runs: list[Path] = typer.Argument(..., help="Run folders or seed groups (one column each).",
                                       metavar="RUN"),
    suite: Path = typer.Option(None, "--suite", help="Suite file [default: the shipped "
                               "suites/default.yaml; for spatial runs suites/spatial.yaml]."),
    out_dir: Path = typer.Option(None, "--out", callback=plain_path,
                                 help="Folder for summary.json, table.md and "
                                 "success_vs_level.png [default: RUN/robustness/<suite>/ for "
                                 "one target, runs/robustness/<stamp>-<suite>/ for several]."),
    starts: int = typer.Option(None, "--starts", help="Random starts per condition "
                               "[default: each run's evaluation.starts, 200]."),
    duration: float = typer.Option(None, "--duration", callback=finite,
                                   help="Horizon of each test [s] [default: each run's "
                                   "evaluation.duration, 6]."),
    eval_seed: int = typer.Option(None, "--eval-seed", help="Seed of the starts and of the "
                                  "perturbation stream [default: each run's evaluation.seed]; "
                                  "another seed gives other, held-out starts."),
    json_out: bool = typer.Option(False, "--json", help="Print one JSON object on stdout."),
    engine: str = typer.Option(None, "--engine", help="Test on this physics engine, native or "
                               "mujoco [default: each run's own] (docs/engines.md)."),
    trust_pickles: bool = TRUST_PICKLES,
) -> None:
    """Success of the greedy policy under each perturbation level, each fixed combination of
    factors, then all at once; for a seed group the mean and the worst seed."""
    from forcerl_cli.experiments.robustness_runs import Budget, run_robustness
    from forcerl_cli.experiments.spatial_runs import is_spatial_target, run_spatial_robustness

    budget = Budget(n_starts=starts, duration=duration, eval_seed=eval_seed, engine=engine)
    run = run_spatial_robustness if any(is_spatial_target(r) for r in runs) else run_robustness
    summary, table, folder = run(list(runs), suite, out_dir, budget, trust_pickles)
    if json_out:
        emit_json(summary)
        return
    typer.echo(table)
    typer.echo(f"written: {folder}")
