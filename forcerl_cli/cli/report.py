"""``forcerl report``: the thesis's figures of a run as PNGs in its figures/ folder."""

from __future__ import annotations

from pathlib import Path

import typer

from .common import finite, user_errors


@user_errors
def report(
    run_dir: Path = typer.Argument(..., help="Run folder written by forcerl train."),
    start: str = typer.Option("1,1", "--start", help="Start Q1,Q2 [rad] of the test simulation "
                              "(the thesis's is 1,1)."),
    hold_force: float = typer.Option(None, "--hold-force", callback=finite,
                                     help="Hand over to the force regulator at success and "
                                     "plot its convergence [N]."),
) -> None:
    """Write the guide heatmap, force, position, path and learning-curve figures."""
    from forcerl_cli.experiments.evaluate_runs import checked_start as parse_start
    from forcerl_cli.viz.figures import make_figures

    files, result = make_figures(run_dir, parse_start(start), hold_force)
    r = result.starts[0]
    typer.echo(f"test from q = ({r.q0[0]:g}, {r.q0[1]:g}): {r.outcome}"
               + (f" at {r.success_s:.3f} s" if r.success_s is not None else ""))
    if hold_force is not None and r.handover is None:
        typer.echo("no hand-over (the test did not succeed): no force_convergence.png")
    for f in files:
        typer.echo(f"written: {f}")
