"""Shared pieces of the commands: one path for user errors, experiment arguments, output."""

from __future__ import annotations

import functools
import json
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

import typer

from forcerl_cli.errors import ForcerlError, error_lines, show_fields_as

F = TypeVar("F", bound=Callable[..., Any])


def user_errors(fn: F) -> F:
    """Print a ``ForcerlError`` as one line per problem on stderr and exit with status 2;
    with ``quiet=True``, no first-run notice either (``kernel_cache``).

    An ``OSError`` that escaped the storage layer's own messages (a path that is a file, a
    read-only folder, a full disk) is one line too, naming the path and the cause.
    """

    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        if kwargs.get("quiet"):  # --quiet: not even the first-run notice
            from forcerl_cli.sim import kernel_cache

            kernel_cache.announce_with(None)
        try:
            return fn(*args, **kwargs)
        except (ForcerlError, OSError) as exc:
            if isinstance(exc, OSError) and exc.errno == 32:  # EPIPE: the reader went away
                raise typer.Exit(code=1) from None
            for line in error_lines(exc) or []:
                typer.echo(line, err=True)
            raise typer.Exit(code=2) from None
        except MemoryError:
            typer.echo("error: out of memory; lower the sizes (forcerl validate shows the "
                       "estimate) or --memory-limit", err=True)
            raise typer.Exit(code=2) from None

    return wrapper  # type: ignore[return-value]


OPTIONS = {"n_starts": "--starts", "out_dir": "--out"}
"""the option of each request field whose flag is not ``--`` + its name in kebab case"""


def option_for(field: str) -> str:
    """The command-line option that sets the library field ``field`` (``hold_force`` ->
    ``--hold-force``): errors name fields, the CLI shows flags."""
    return OPTIONS.get(field, "--" + field.replace("_", "-"))


show_fields_as(option_for)  # also in the workers a command spawns: they import this module


def finite(value: float | None) -> float | None:
    """Typer callback: refuse NaN and infinities for a number option."""
    import math

    if value is not None and not math.isfinite(value):
        raise typer.BadParameter(f"{value!r}: must be a finite number")
    return value


def plain_path(value: Path | None) -> Path | None:
    """Typer callback: refuse control characters (a newline, an escape) in an output path."""
    if value is not None and any(ord(c) < 32 or ord(c) == 127 for c in str(value)):
        raise typer.BadParameter(f"{str(value)!r}: control characters are not allowed in a "
                                 "path")
    return value


def _set_memory_limit(value: str | None) -> str | None:
    if value is not None:
        import os

        from forcerl_cli.io.resources import ENV, ResourceError, parse_limit

        try:
            parse_limit(value)
        except ResourceError as exc:
            raise typer.BadParameter(str(exc)) from None
        os.environ[ENV] = value  # seed-group workers inherit it
    return value


MEMORY_LIMIT = typer.Option(
    None, "--memory-limit", callback=_set_memory_limit, metavar="SIZE",
    help="Refuse to start above this much memory (e.g. 8G, or 0.8 of the available memory; "
    "env FORCERL_MEMORY_LIMIT) [default: half the available memory].")


TRUST_PICKLES = typer.Option(
    False, "--trust-pickles", help="Load an SB3 run written by an older forcerl (model.zip, "
    "replay_buffer.pkl). These hold pickles, and loading a pickle runs code from the file: "
    "only for folders you made yourself or trust.")


def split_experiment_args(args: list[str] | None) -> tuple[str | None, list[str]]:
    """``[FILE] [key=value ...]`` -> (file or None for the built-in default, overrides)."""
    args = list(args or [])
    if args and ("=" not in args[0] or Path(args[0]).exists()):  # a file or a preset name
        return args[0], args[1:]
    return None, args


def load_from_args(args: list[str] | None):  # -> ExperimentConfig
    from forcerl_cli.config import load_experiment
    from forcerl_cli.config.loading import ignored_overrides

    path, overrides = split_experiment_args(args)
    cfg = load_experiment(path, overrides)
    for line in ignored_overrides(cfg, overrides):
        typer.echo(f"warning: {line}", err=True)
    return cfg


def command_line() -> str:
    """The command as the user typed it (for command.txt and traces): read here, at the
    edge, and handed to the library, which never reads ``sys.argv``.  Every secret a
    storage URL can carry is redacted (``errors.redact``): command.txt, group.json, the
    lock and the traces never hold a password."""
    import shlex

    from forcerl_cli.errors import redact

    return shlex.join([Path(sys.argv[0]).name, *(redact(a) for a in sys.argv[1:])])


def emit_json(obj: Any) -> None:
    """One JSON object on stdout; NaN and infinities become null (never invalid JSON)."""
    clean = json_safe(json.loads(json.dumps(obj, default=_json_default)))
    sys.stdout.write(json.dumps(clean, indent=None, allow_nan=False) + "\n")


def json_safe(o: Any) -> Any:
    """``o`` with every non-finite float replaced by None."""
    import math

    if isinstance(o, float):
        return o if math.isfinite(o) else None
    if isinstance(o, dict):
        return {k: json_safe(v) for k, v in o.items()}
    if isinstance(o, list | tuple):
        return [json_safe(v) for v in o]
    return o


def _json_default(o: Any) -> Any:
    import numpy as np

    if isinstance(o, np.integer):
        return int(o)
    if isinstance(o, np.floating):
        return float(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(type(o))


def _presets() -> str:
    from forcerl_cli.config import preset_names

    return ", ".join(preset_names())


PRESETS = _presets()
"""the built-in presets, from the package's presets/ folder: ``'fast, recommended, ...'``"""


def _experiment_help() -> str:
    from forcerl_cli.config import DEFAULT_PRESET

    return (f"experiment YAML file or built-in preset name ({PRESETS}; default: "
            f"{DEFAULT_PRESET}), then dotted overrides such as learning.alpha=0.2 seed=3")


EXPERIMENT_HELP = _experiment_help()


def refuse_spatial(cfg: Any, what: str) -> None:
    """``what`` (a seed group, a study, a sweep) does not run a spatial experiment yet."""
    from forcerl_cli.config import is_spatial
    from forcerl_cli.errors import ConfigError

    if is_spatial(cfg):
        raise ConfigError(f"{what}: a spatial experiment ({cfg.name}) is not supported yet; "
                          f"train one run per seed (forcerl train {cfg.name} seed=N) and "
                          "measure each with forcerl evaluate RUN")
