"""Shared pieces of the commands: one path for user errors, experiment arguments, output."""

from __future__ import annotations

import functools
import json
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

import typer

from forcerl_cli.errors import ForcerlError

F = TypeVar("F", bound=Callable[..., Any])


def user_errors(fn: F) -> F:
    """Print a ``ForcerlError`` as one line per problem on stderr and exit with status 2."""

    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return fn(*args, **kwargs)
        except ForcerlError as exc:
            problems = getattr(exc, "problems", None) or [str(exc)]
            for line in problems:
                typer.echo(f"error: {line}", err=True)
            raise typer.Exit(code=2) from None

    return wrapper  # type: ignore[return-value]


def split_experiment_args(args: list[str] | None) -> tuple[str | None, list[str]]:
    """``[FILE] [key=value ...]`` -> (file or None for the built-in default, overrides)."""
    args = list(args or [])
    if args and ("=" not in args[0] or Path(args[0]).exists()):  # a file or a preset name
        return args[0], args[1:]
    return None, args


def load_from_args(args: list[str] | None):  # -> ExperimentConfig
    from forcerl_cli.config import load_experiment

    path, overrides = split_experiment_args(args)
    return load_experiment(path, overrides)


def emit_json(obj: Any) -> None:
    sys.stdout.write(json.dumps(obj, indent=None, default=_json_default) + "\n")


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


EXPERIMENT_HELP = ("experiment YAML file or built-in preset name (thesis, thesis-appendix, "
                   "recommended, fast; default: recommended), then dotted overrides such as "
                   "learning.alpha=0.2 seed=3")
