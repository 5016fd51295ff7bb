"""Exception types: every error a user can cause is a ``ForcerlError``.

The CLI prints a ``ForcerlError`` as one line (per problem) and exits with status 2;
any other exception is a bug and shows its traceback.
"""

from __future__ import annotations


class ForcerlError(Exception):
    """Base class of all user-facing errors."""


class ConfigError(ForcerlError, ValueError):
    """An experiment file or override is invalid.  ``problems`` lists every finding."""

    def __init__(self, problems: list[str] | str):
        self.problems = [problems] if isinstance(problems, str) else list(problems)
        super().__init__("\n".join(self.problems))


class CheckpointError(ForcerlError):
    """A run folder or Q-table file is missing, corrupt, or does not fit the config."""


class SimulationError(ForcerlError, RuntimeError):
    """The integrator blew up (NaN, inf or runaway joint speed)."""


class EvaluationError(ForcerlError, ValueError):
    """An evaluation request is invalid (unknown policy, a start inside the wall, ...)."""


class StorageError(CheckpointError):
    """The operating system refused a read or write (disk full, read-only, permissions...)."""


class TraceError(ForcerlError):
    """A trace file is missing, corrupt, truncated or not a forcerl trace, or a trace option
    is invalid."""


def error_lines(exc: BaseException) -> list[str] | None:
    """What the CLI prints for a user error (``error: ...`` lines, exit status 2): a
    ``ForcerlError``'s problems, or an ``OSError`` naming its path and cause; None for any
    other exception (a bug: its traceback shows)."""
    if isinstance(exc, ForcerlError):
        problems = getattr(exc, "problems", None) or [str(exc)]
        return [f"error: {' '.join(str(line).split())}" for line in problems]
    if isinstance(exc, OSError):
        where = exc.filename if exc.filename is not None else "forcerl"
        return [f"error: {where}: {exc.strerror or exc}"]
    return None
