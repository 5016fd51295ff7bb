"""``forcerl validate``: print the resolved experiment, or every error in it."""

from __future__ import annotations

import typer

from .common import EXPERIMENT_HELP, MEMORY_LIMIT, load_from_args, user_errors


@user_errors
def validate(
    args: list[str] = typer.Argument(None, help=EXPERIMENT_HELP, show_default=False,
                                    metavar="EXPERIMENT"),
    explain: bool = typer.Option(False, "--explain", help="Document every key instead."),
    memory_limit: str = MEMORY_LIMIT,
) -> None:
    """Check an experiment file and print the resolved config (every default filled in)."""
    if explain:
        from forcerl_cli.config import explain as explain_text

        typer.echo(explain_text())
        return
    from forcerl_cli.io import resources

    cfg = load_from_args(args)
    estimate = resources.training_estimate(cfg, cfg.episodes.count)
    typer.echo(f"# {cfg.name}: valid (fingerprint {cfg.fingerprint()}, "
               f"Q-table {' x '.join(map(str, cfg.table_shape))})")
    cap, source = resources.limit()
    typer.echo(f"# memory estimate for training: {estimate.describe()}; limit "
               f"{resources.human(cap)} ({source})")
    resources.check(estimate, f"training {cfg.name}")
    typer.echo(cfg.to_yaml().rstrip())
