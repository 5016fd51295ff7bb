"""``forcerl report``: the thesis's figures of a run as PNGs in its figures/ folder; of a
seed group, each seed's figures and the group's curves in GROUP/figures/."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import typer

if TYPE_CHECKING:
    from forcerl_cli.evaluation.protocol import EvaluationResult

from .common import TRUST_PICKLES, finite, user_errors


@user_errors
def report(
    run_dir: Path = typer.Argument(..., help="Run folder written by forcerl train."),
    start: str = typer.Option("1,1", "--start", help="Start Q1,Q2 [rad] of the test simulation "
                              "(the thesis's is 1,1)."),
    hold_force: float = typer.Option(None, "--hold-force", callback=finite,
                                     help="Hand over to the force regulator at success and "
                                     "plot its convergence [N]."),
    trust_pickles: bool = TRUST_PICKLES,
) -> None:
    """Write the guide heatmap, force, position, path and learning-curve figures."""
    from forcerl_cli.experiments.evaluate_runs import checked_start as parse_start
    from forcerl_cli.runs.groups import group_runs, is_group

    at = parse_start(start)
    if is_group(run_dir):  # a seed group: each seed's figures, then the group's curves
        from forcerl_cli.viz.group_figures import group_figures

        got = group_figures(run_dir, *group_runs(run_dir), at, hold_force, trust_pickles)
        for run, seed_files, result in got.seeds:
            _tested(result, hold_force, f"{run.name}: ")
            for f in seed_files:
                typer.echo(f"written: {f}")
        for line in got.left_out:
            typer.echo(f"warning: {line}", err=True)
        files = got.files
    else:
        from forcerl_cli.viz.figures import make_figures

        files, result = make_figures(run_dir, at, hold_force, trust_pickles)
        _tested(result, hold_force)
    for f in files:
        typer.echo(f"written: {f}")


def _tested(result: EvaluationResult, hold_force: float | None, prefix: str = "") -> None:
    """The test simulation's outcome, and why there is no force figure."""
    r = result.starts[0]
    typer.echo(f"{prefix}test from q = ({r.q0[0]:g}, {r.q0[1]:g}): {r.outcome}"
               + (f" at {r.success_s:.3f} s" if r.success_s is not None else ""))
    if hold_force is not None and r.handover is None:
        typer.echo(f"{prefix}no hand-over (the test did not succeed): no force_convergence.png")
