"""``forcerl robustness``: learned policies under a suite of perturbations."""

from __future__ import annotations

from pathlib import Path

import typer

from .common import emit_json, plain_path, user_errors


@user_errors
def robustness(
    runs: list[Path] = typer.Argument(..., help="Run folders or seed groups (one column each).",
                                       metavar="RUN"),
    suite: Path = typer.Option(None, "--suite", help="Suite file [default: the shipped "
                               "experiments/suites/default.yaml]."),
    out_dir: Path = typer.Option(None, "--out", callback=plain_path,
                                 help="Folder for summary.json, table.md and "
                                 "success_vs_level.png [default: RUN/robustness/<suite>/ for "
                                 "one target, runs/robustness/<stamp>-<suite>/ for several]."),
    json_out: bool = typer.Option(False, "--json", help="Print one JSON object on stdout."),
) -> None:
    """Success of the greedy policy under each perturbation level, then all at once."""
    from forcerl_cli.experiments.robustness_runs import run_robustness

    summary, table, folder = run_robustness(list(runs), suite, out_dir)
    if json_out:
        emit_json(summary)
        return
    typer.echo(table)
    typer.echo(f"written: {folder}")
