"""The ``forcerl`` application: registers one command per module."""

from __future__ import annotations

import gc
import sys
from typing import Any

import typer
from typer.core import TyperGroup

from .evaluate import evaluate
from .replay import replay
from .report import report
from .resume import resume
from .robustness import robustness
from .study import study
from .sweep import sweep
from .train import train
from .validate import validate

# typer >= 0.20 vendors click; its exception classes are the ones raised
UsageError = typer.BadParameter.__mro__[1]
ClickException = typer.BadParameter.__mro__[2]

class OneLineErrors(TyperGroup):
    """Usage errors (unknown option, bad value, missing argument) as one line on stderr,
    exit status 2, like every other user error; ``--help`` shows the usage."""

    def main(self, *args: Any, standalone_mode: bool = True, **kwargs: Any) -> Any:
        try:
            rv = super().main(*args, standalone_mode=False, **kwargs)
        except UsageError as exc:
            cmd = exc.ctx.command_path if exc.ctx is not None else "forcerl"
            msg = " ".join(exc.format_message().split())
            typer.echo(f"error: {cmd}: {msg} (see {cmd} --help)", err=True)
            rv = 2
        except ClickException as exc:
            typer.echo(f"error: {' '.join(exc.format_message().split())}", err=True)
            rv = exc.exit_code
        except typer.Abort:
            typer.echo("error: aborted", err=True)
            rv = 130
        if not standalone_mode:
            return rv
        sys.exit(rv if isinstance(rv, int) else 0)


app = typer.Typer(
    cls=OneLineErrors,
    name="forcerl",
    help="Learned robotic force control: a 2-link arm learns with tabular Q-learning to find "
    "a two-stage wall and push into its recess.",
    no_args_is_help=True,
    pretty_exceptions_show_locals=False,
    add_completion=False,
)
app.command()(train)
app.command()(resume)
app.command("addrun", help="Alias of resume (the thesis's name).")(resume)
app.command()(validate)
app.command()(evaluate)
app.command("report")(report)
app.command()(replay)
app.command()(study)
app.command()(robustness)
app.command()(sweep)


def main() -> None:
    """The console entry point: run one command, then exit the process."""
    try:
        app()
    finally:
        # the process ends here: exempt what the command built (numba's compiled code, the
        # imported libraries) from the garbage collections of interpreter shutdown, which
        # cost 0.1-0.2 s; at-exit handlers and finalizers run as usual
        gc.freeze()
