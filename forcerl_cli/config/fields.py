"""The values of a config field: coercion, the per-field checks, and the section base class
whose ``__post_init__`` runs them (``docs/experiments.md``)."""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Mapping
from dataclasses import fields
from typing import Any, get_type_hints

from forcerl_cli.errors import ConfigError, suggest

SECTION_NAMES: dict[type, str] = {}
"""the file's name of each section class (filled in by ``config.sections``)"""


@functools.cache
def field_types(cls: type) -> dict[str, Any]:
    """The resolved annotation of each field of a config section (resolved once per class:
    ``typing.get_type_hints`` costs more than the rest of a section's validation)."""
    return get_type_hints(cls)


class Section:
    """Validation on construction for a config section (a frozen dataclass)."""

    __slots__ = ()

    def __post_init__(self) -> None:
        name = SECTION_NAMES.get(type(self), type(self).__name__)
        problems = []
        hints = field_types(type(self))
        for f in fields(self):  # type: ignore[arg-type]
            value = getattr(self, f.name)
            v, problem = checked(name, f.name, value, hints[f.name], f.metadata, strings=False)
            if problem:
                problems.append(problem)
            elif v is not value:  # an int given for a float field
                object.__setattr__(self, f.name, v)
        if problems:
            raise ConfigError(problems)



class Factor(tuple):
    """A perturbation factor: one value (lo == hi) or a range [lo, hi] sampled per episode."""

    __slots__ = ()

    @property
    def lo(self) -> float:
        return self[0]

    @property
    def hi(self) -> float:
        return self[1]

    @property
    def ranged(self) -> bool:
        return self[0] != self[1]

    def as_yaml(self) -> float | list[float]:
        return float(self[0]) if not self.ranged else [float(self[0]), float(self[1])]


MAX_INT = 2**62  # integers a kernel's int64 arithmetic holds with room to spare


def name_problem(value: Any) -> str | None:
    """Why ``value`` cannot name a folder under the runs folder (None: it can)."""
    if not isinstance(value, str) or not value:
        return "must be a non-empty string"
    if any(ord(c) < 32 or ord(c) == 127 for c in value):
        return "control characters are not allowed"
    if "/" in value or "\\" in value or value in (".", "..") or value.startswith("."):
        return "must be a plain folder name (no '/', no leading '.')"
    if len(value.encode()) > 100:
        return "at most 100 bytes"
    return None


def coerce(kind: type, value: Any) -> Any:
    """Value as ``kind`` or None.  Numbers written as strings ('1e4') are accepted."""
    if isinstance(value, bool):
        return value if kind is bool else None
    if kind is bool:
        return None
    if kind not in _COERCE:
        raise TypeError(kind)
    return _COERCE[kind](value)


def _as_int(value: Any) -> int | None:
    if isinstance(value, int):
        return value
    if isinstance(value, float) and value.is_integer():
        return int(value)
    return None


def _as_float(value: Any) -> float | None:
    if isinstance(value, int | float):
        return float(value)
    if isinstance(value, str):
        try:
            return float(value)
        except ValueError:
            return None
    return None


def _as_factor(value: Any) -> Factor | None:
    if isinstance(value, list | tuple) and len(value) == 2:
        lo, hi = coerce(float, value[0]), coerce(float, value[1])
    else:
        lo = hi = coerce(float, value)
    if lo is None or hi is None or not (math.isfinite(lo) and math.isfinite(hi)):
        return None
    return Factor((lo, hi))


_COERCE: dict[type, Callable[[Any], Any]] = {
    int: _as_int, float: _as_float, Factor: _as_factor,
    str: lambda v: v if isinstance(v, str) else None,
}


TYPE_WORD = {float: "a number", int: "an integer", bool: "true or false", str: "a string",
              Factor: "a number or a range [min, max]"}


def checked(section: str, key: str, value: Any, kind: type, meta: Mapping[str, Any],
            strings: bool = True) -> tuple[Any, str | None]:
    """(``value`` as ``kind``, None) or (None, its one-line problem): the one check of a
    field's value, for a file (``strings``: numbers may be written '1e4') and for a section
    built in Python alike."""
    v = coerce(kind, value) if strings or kind is str or not isinstance(value, str) else None
    if v is None or (kind is float and not math.isfinite(v)):
        return None, f"{section}.{key} = {value!r}: must be {TYPE_WORD[kind]}"
    return v, value_problem(section, key, value, v, meta)


def value_problem(section: str, key: str, shown: Any, v: Any,
                   meta: Mapping[str, Any]) -> str | None:
    """The problem with value ``v`` (typed; ``shown`` as given) of ``section.key``, if any."""
    if isinstance(v, int) and not isinstance(v, bool) and abs(v) >= MAX_INT:
        return f"{section}.{key} = {shown!r}: must be below 2^62"
    choices = meta.get("choices")
    if choices and v not in choices:
        return (f"{section}.{key} = {shown!r}: must be one of {', '.join(choices)}"
                f"{suggest(v, choices, otherwise='')}")
    check = meta.get("check")
    if isinstance(v, Factor):
        if v.lo > v.hi:
            return f"{section}.{key} = {shown!r}: a range [min, max] needs min <= max"
        if check and not (check[0](v.lo) and check[0](v.hi)):
            return f"{section}.{key} = {shown!r}: {check[1]}{unit(meta['doc'])}"
        return None
    if check and not check[0](v):
        return f"{section}.{key} = {shown!r}: {check[1]}{unit(meta['doc'])}"
    return None


def unit(doc: str) -> str:
    if "[" in doc and doc.endswith("]"):
        return " " + doc[doc.rindex("["):]
    return ""


