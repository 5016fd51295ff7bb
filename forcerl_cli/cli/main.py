"""The ``forcerl`` application: registers one command per module."""

from __future__ import annotations

import gc
import sys
from typing import Any

import typer
from typer.core import TyperGroup

from .evaluate import evaluate
from .examples import epilog
from .replay import replay
from .report import report
from .resume import resume
from .robustness import robustness
from .scene import scene
from .study import study
from .sweep import sweep
from .train import train
from .validate import validate
from .watch import watch

# typer >= 0.20 vendors click; its exception classes are the ones raised
UsageError = typer.BadParameter.__mro__[1]
ClickException = typer.BadParameter.__mro__[2]
NoArgsIsHelpError = getattr(sys.modules[UsageError.__module__], "NoArgsIsHelpError", ())


class OneLineErrors(TyperGroup):
    """Usage errors (unknown option, bad value, missing argument) as one line on stderr,
    exit status 2, like every other user error; ``--help`` shows the usage.  Plain
    ``forcerl`` prints the help on stderr and exits 2, as click does for a missing command."""

    def main(self, *args: Any, standalone_mode: bool = True, **kwargs: Any) -> Any:
        try:
            rv = super().main(*args, standalone_mode=False, **kwargs)
        except NoArgsIsHelpError as exc:
            typer.echo(exc.format_message(), err=True)
            rv = 2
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

    def format_commands(self, ctx: Any, formatter: Any) -> None:
        """Each command with the first paragraph of its help, wrapped, never cut short."""
        rows = []
        for name in self.list_commands(ctx):
            cmd = self.get_command(ctx, name)
            if cmd is not None and not cmd.hidden:
                text = cmd.short_help or (cmd.help or "").split("\n\n")[0]
                rows.append((name, " ".join(text.split())))
        if rows:
            with formatter.section("Commands"):
                formatter.write_dl(rows)


def version() -> str:
    """The installed forcerl's version (the package's own without installed metadata)."""
    from importlib import metadata

    try:
        return metadata.version("forcerl")
    except metadata.PackageNotFoundError:
        from forcerl_cli import __version__

        return __version__


def _print_version(value: bool) -> None:
    if value:
        typer.echo(f"forcerl {version()}")
        raise typer.Exit()


app = typer.Typer(
    cls=OneLineErrors,
    name="forcerl",
    help="Learned robotic force control: a 2-link arm learns with tabular Q-learning to find "
    "a two-stage wall and push into its recess.",
    epilog="Start with: forcerl train fast, then the evaluate command it prints. "
    "forcerl COMMAND --help shows a command's options and examples.",
    no_args_is_help=True,
    pretty_exceptions_show_locals=False,
    add_completion=False,
    # help texts are plain text: brackets such as [default: ...] or [key=value ...] are
    # shown as written, not read as Rich markup
    rich_markup_mode=None,
)


@app.callback()
def _root(
    show_version: bool = typer.Option(False, "--version", is_eager=True,
                                      callback=_print_version,
                                      help="Print forcerl's version and exit."),
) -> None:
    pass


def _command(fn: Any, name: str | None = None, **kwargs: Any) -> None:
    """Register ``fn`` as the command ``name`` (default: the function's name) with its
    examples as the help's epilog."""
    name = name or fn.__name__
    app.command(name, epilog=epilog(name), **kwargs)(fn)


_command(train)
_command(resume)
_command(resume, "addrun", help="Alias of resume (the thesis's name).")
_command(validate)
_command(evaluate)
_command(report)
_command(replay)
_command(study)
_command(robustness)
_command(sweep)
_command(watch)
_command(scene)


def main() -> None:
    """The console entry point: run one command, then exit the process."""
    from forcerl_cli.sim import kernel_cache

    # started: from here the command handles Ctrl-C itself (a saved run, exit 130), and the
    # start-up hook of ``forcerl_cli/__init__`` ("nothing was done") no longer speaks for it
    sys.excepthook = sys.__excepthook__

    # before numba compiles on a cold cache (a first run), one line says why it waits
    kernel_cache.announce_with(lambda line: typer.echo(line, err=True))
    try:
        app()
    finally:
        # the process ends here: exempt what the command built (numba's compiled code, the
        # imported libraries) from the garbage collections of interpreter shutdown, which
        # cost 0.1-0.2 s; at-exit handlers and finalizers run as usual
        gc.freeze()
