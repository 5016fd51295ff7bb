"""Exception types: every error a user can cause is a ``ForcerlError``.

The CLI prints a ``ForcerlError`` as one line (per problem) and exits with status 2;
any other exception is a bug and shows its traceback.
"""

from __future__ import annotations

import difflib
import re
from collections.abc import Callable, Iterable


class ForcerlError(Exception):
    """Base class of all user-facing errors.

    ``field`` names the request field the message begins with (``"start"``), ``also`` the
    fields named further on: the library speaks of its own parameters, and the CLI, which
    knows which option sets which field, shows each as its flag (``--start``).
    """

    def __init__(self, *args: object, field: str | None = None,
                 also: tuple[str, ...] = ()) -> None:
        super().__init__(*args)
        self.field = field
        self.also = also


class ConfigError(ForcerlError, ValueError):
    """An experiment file or override is invalid.  ``problems`` lists every finding."""

    def __init__(self, problems: list[str] | str, *, field: str | None = None,
                 also: tuple[str, ...] = ()) -> None:
        self.problems = [problems] if isinstance(problems, str) else list(problems)
        super().__init__("\n".join(self.problems), field=field, also=also)


class CheckpointError(ForcerlError):
    """A run folder or Q-table file is missing, corrupt, or does not fit the config."""


class SimulationError(ForcerlError, RuntimeError):
    """The integrator blew up (NaN, inf or runaway joint speed)."""


class EvaluationError(ForcerlError, ValueError):
    """An evaluation request is invalid (unknown policy, a start inside the wall, ...)."""


class StorageError(CheckpointError):
    """The operating system refused a read or write (disk full, read-only, permissions...)."""


class DatabaseError(ForcerlError):
    """A study storage URL is malformed, or its database cannot be reached or failed."""


class TraceError(ForcerlError):
    """A trace file is missing, corrupt, truncated or not a forcerl trace, or a trace option
    is invalid."""


_URL_CREDENTIALS = re.compile(r"(?P<head>[A-Za-z][A-Za-z0-9+.-]*://[^/\s:@'\"]*):(?:[^@\n]*@)+")
_QUERY_SECRET = re.compile(r"(?P<head>[?&;](?:password|passwd|pwd|pass|secret|token|"
                           r"sslpassword|api_key|apikey)=)[^&;#\s'\"]*", re.IGNORECASE)
REDACTED = "***"


def redact(text: str) -> str:
    """``text`` (a storage URL, a command line, a message) without any secret a URL can
    carry: ``scheme://user:password@host`` becomes ``scheme://user@host``, and the value of
    ``?password=`` (``&password=``, ``token=``, ...) becomes ``***``.  A password runs to
    the last ``@`` of its line: a raw ``@`` or space in it is hidden too (at worst more is
    hidden).  The one redaction: everything that writes or prints a storage URL or a
    command line goes through it, and so does every error line (a password belongs in
    ``PGPASSWORD`` or ``~/.pgpass``, never in a file or a message)."""
    text = _URL_CREDENTIALS.sub(lambda m: f"{m['head']}@", text)
    return _QUERY_SECRET.sub(lambda m: m["head"] + REDACTED, text)


def suggest(key: object, valid: Iterable[str], otherwise: str | None = None,
            cutoff: float = 0.5) -> str:
    """The one did-you-mean of every file a user writes: ``"; did you mean 'X'?"`` for the
    valid name nearest to ``key``, else ``otherwise`` (None: ``"; valid keys: a, b"``).
    Never the key itself (it is valid elsewhere: the caller says where)."""
    valid = [v for v in valid if v != str(key)]
    close = difflib.get_close_matches(str(key), valid, n=1, cutoff=cutoff)
    if close:
        return f"; did you mean {close[0]!r}?"
    return f"; valid keys: {', '.join(valid)}" if otherwise is None else otherwise


_shown_as: list[Callable[[str], str]] = []


def show_fields_as(flag: Callable[[str], str]) -> None:
    """From now on in this process (and in the worker processes a command spawns, which
    import the same entry point), ``error_lines`` shows a field as ``flag(field)``: the CLI
    installs its option names (``cli.common.option_for``)."""
    _shown_as[:] = [flag]


def error_lines(exc: BaseException, flag: Callable[[str], str] | None = None
                ) -> list[str] | None:
    """What the CLI prints for a user error (``error: ...`` lines, exit status 2): a
    ``ForcerlError``'s problems, or an ``OSError`` naming its path and cause; None for any
    other exception (a bug: its traceback shows).  ``flag(field)`` is the option that sets
    a field (default: what ``show_fields_as`` installed): the fields an error names
    (``field``, ``also``) are shown as those options."""
    flag = flag or next(iter(_shown_as), None)
    if isinstance(exc, ForcerlError):
        problems = getattr(exc, "problems", None) or [str(exc)]
        if flag is not None:
            problems = [flagged(str(line), exc, flag) for line in problems]
        return [redact(f"error: {' '.join(str(line).split())}") for line in problems]
    if isinstance(exc, OSError):
        where = exc.filename if exc.filename is not None else "forcerl"
        return [redact(f"error: {where}: {exc.strerror or exc}")]
    return None


def flagged(line: str, exc: ForcerlError, flag: Callable[[str], str]) -> str:
    """``line`` with the field it begins with, and the other fields it names, as options."""
    field = exc.field
    if field and re.match(rf"{re.escape(field)}(?=[\s:=]|$)", line):
        line = flag(field) + line[len(field):]
    for name in exc.also:
        line = re.sub(rf"(?<![\w.:/-]){re.escape(name)}(?![\w.:/-])", flag(name), line)
    return line
