"""``forcerl validate``: print the resolved experiment, or every error in it."""

from __future__ import annotations

from typing import Any

import typer

from .common import EXPERIMENT_HELP, MEMORY_LIMIT, load_from_args, user_errors


@user_errors
def validate(
    args: list[str] = typer.Argument(None, help=EXPERIMENT_HELP, show_default=False,
                                    metavar="EXPERIMENT"),
    explain: bool = typer.Option(False, "--explain", help="Document every key of the "
                                 "experiment's kind (planar, or spatial) instead."),
    memory_limit: str = MEMORY_LIMIT,
) -> None:
    """Check an experiment file and print the resolved config (every default filled in)."""
    if explain:  # the keys of the experiment's kind: a spatial file's are its own
        from forcerl_cli.config import explain as explain_text
        from forcerl_cli.config import is_spatial

        typer.echo(explain_text(spatial=bool(args) and is_spatial(load_from_args(args))))
        return
    from forcerl_cli.io import resources

    cfg = load_from_args(args)
    estimate = resources.training_estimate(cfg, cfg.episodes.count)
    typer.echo(f"# {cfg.name}: valid (fingerprint {cfg.fingerprint()}, {_learner(cfg)})")
    cap, source = resources.limit()
    typer.echo(f"# memory estimate for training: {estimate.describe()}; limit "
               f"{resources.human(cap)} ({source})")
    resources.check(estimate, f"training {cfg.name}")
    typer.echo(cfg.to_yaml().rstrip())


def _learner(cfg: Any) -> str:
    """What trains: the Q-table's shape, or the SB3 algorithm; a spatial experiment's robot
    is loaded (``sim.robot``: a model or tool site that cannot be used is an error here)."""
    from forcerl_cli.config import is_spatial

    if not is_spatial(cfg):
        return f"Q-table {' x '.join(map(str, cfg.table_shape))}"
    from forcerl_cli.rl.spatial_task import table_shape
    from forcerl_cli.sim.robot import load_robot

    robot = load_robot(cfg.scene.model, cfg.scene.tool_site)
    arm = f"robot {robot.source}, {robot.n_joints} joints to site {cfg.scene.tool_site!r}"
    if cfg.learning.algorithm != "q_learning":
        return f"{arm}, learner {cfg.learning.algorithm}"
    return f"{arm}, Q-table {' x '.join(map(str, table_shape(cfg)))}"
