"""The ``forcerl`` application: registers one command per module."""

from __future__ import annotations

import typer

from .evaluate import evaluate
from .replay import replay
from .report import report
from .resume import resume
from .robustness import robustness
from .study import study
from .train import train
from .validate import validate

app = typer.Typer(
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


def main() -> None:
    app()
