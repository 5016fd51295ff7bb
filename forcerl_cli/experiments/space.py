"""Search spaces of ``forcerl sweep``: dotted experiment keys with their distributions.

A space file is YAML, one entry per dotted key of the experiment schema (``config.SECTIONS``)::

    learning.tool_bin_width: {low: 0.06, high: 0.16}          # float, uniform
    learning.success_bonus: {low: 1, high: 100, log: true}    # float, log-uniform
    episodes.count: {low: 150, high: 300, step: 50}           # int field: integers
    learning.learning_rate: {choices: [mean, count]}          # any field: categorical

A ``low``/``high`` range takes its kind from the field (int fields give integers, float
fields floats; ``step`` and ``log`` are optional, not both); strings and booleans need
``choices``, which are numbers, strings, booleans or null.  Every bound and choice is
checked against the field's own rule (and the cross-field rules of the base experiment), so
a sweep never samples an invalid experiment.  Every problem is one line naming the key.

``sb3.NAME`` searches a hyperparameter of the base experiment's SB3 learner
(``learning.algorithm`` dqn, ppo or a2c), its kind taken from the learner's constructor
(``sb3_params.key_kind``) and its values checked like an experiment file's ``sb3:`` section::

    sb3.learning_rate: {low: 1.0e-4, high: 3.0e-3, log: true}
    sb3.batch_size: {choices: [32, 64, 128]}
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

from forcerl_cli.config import (
    SB3_SECTION,
    SECTIONS,
    TOP_LEVEL,
    ExperimentConfig,
    field_types,
    read_yaml,
)
from forcerl_cli.errors import ConfigError, suggest

RANGE_KEYS = ("low", "high", "step", "log")
SPACE_HOLDS = ("a mapping of dotted keys to distributions, e.g. 'learning.alpha: {low: 0.05, "
               "high: 0.5}'")


@dataclass(frozen=True, slots=True)
class Param:
    """One searched key: a float or int range, or categorical choices."""

    key: str
    kind: str
    """float, int or categorical"""
    low: float | int | None = None
    high: float | int | None = None
    step: float | int | None = None
    log: bool = False
    choices: tuple[Any, ...] = ()

    def spec(self) -> dict[str, Any]:
        """JSON-ready description (stored with the study; two spaces agree if specs do)."""
        if self.kind == "categorical":
            return {"key": self.key, "choices": list(self.choices)}
        return {"key": self.key, "kind": self.kind, "low": self.low, "high": self.high,
                "step": self.step, "log": self.log}

    def distribution(self) -> Any:
        """The Optuna distribution of this key."""
        from optuna.distributions import (
            CategoricalDistribution,
            FloatDistribution,
            IntDistribution,
        )

        if self.kind == "categorical":
            return CategoricalDistribution(list(self.choices))
        if self.kind == "int":
            return IntDistribution(int(self.low), int(self.high), log=self.log,
                                   step=int(self.step or 1))
        return FloatDistribution(float(self.low), float(self.high), log=self.log,
                                 step=self.step)

    def override(self, value: Any) -> str:
        """``key=value`` as ``load_experiment`` takes it."""
        return f"{self.key}={json.dumps(value)}"


@dataclass(frozen=True, slots=True)
class Space:
    params: tuple[Param, ...]
    source: str

    def spec(self) -> list[dict[str, Any]]:
        return [p.spec() for p in self.params]

    def fingerprint(self) -> str:
        return json.dumps(self.spec(), sort_keys=True)

    def overrides(self, values: Mapping[str, Any]) -> list[str]:
        return [p.override(values[p.key]) for p in self.params]

    def replaces(self, overrides: Iterable[str]) -> list[str]:
        """The ``key=value`` overrides whose key this space searches: each trial's value
        replaces them."""
        keys = {p.key for p in self.params}
        return [o for o in overrides if o.partition("=")[0].strip() in keys]


def _field_kinds() -> dict[str, type]:
    kinds: dict[str, type] = {"seed": int, "name": str}
    for section, cls in SECTIONS.items():
        hints = field_types(cls)
        for f in fields(cls):
            kinds[f"{section}.{f.name}"] = hints[f.name]
    return kinds


def _sb3_kind(base: Mapping[str, Any], key: str, source: str) -> type:
    """The kind of an SB3 hyperparameter ``sb3.NAME`` for the base experiment's learner."""
    from forcerl_cli import sb3_params

    name = key.removeprefix(SB3_SECTION + ".")
    if not name or "." in name:
        raise ConfigError(f"{source}: {key}: give one hyperparameter, sb3.NAME (values "
                          "inside policy_kwargs cannot be searched)")
    algorithm = (base.get("learning") or {}).get("algorithm", "q_learning")
    return sb3_params.key_kind(algorithm, name, source)


def _number(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


def _parse_param(key: str, kind: type, body: Any, where: str) -> Param:
    if not isinstance(body, Mapping):
        raise ConfigError(f"{where}: {key} = {body!r}: must be a mapping such as "
                          "{low: 0.1, high: 0.5} or {choices: [a, b]}")
    if "choices" in body:
        return _parse_choices(key, body, where)
    return _parse_range(key, kind, body, where)


def _parse_choices(key: str, body: Mapping[str, Any], where: str) -> Param:
    """``{choices: [a, b, ...]}``: categorical, any JSON scalars, no duplicates."""
    extra = sorted(set(body) - {"choices"})
    if extra:
        raise ConfigError(f"{where}: {key}: 'choices' takes no {', '.join(extra)}")
    choices = body["choices"]
    if not isinstance(choices, list) or not choices:
        raise ConfigError(f"{where}: {key}.choices = {choices!r}: must be a non-empty list")
    if not all(c is None or isinstance(c, bool | int | float | str) for c in choices):
        raise ConfigError(f"{where}: {key}.choices = {choices!r}: each choice must be a "
                          "number, string, boolean or null")
    if len({json.dumps(c) for c in choices}) != len(choices):
        raise ConfigError(f"{where}: {key}.choices = {choices!r}: has a duplicate")
    return Param(key, "categorical", choices=tuple(choices))


def _parse_range(key: str, kind: type, body: Mapping[str, Any], where: str) -> Param:
    """``{low, high[, step | log]}`` of an int or float field."""
    unknown = [k for k in body if k not in RANGE_KEYS]
    if unknown:
        hint = suggest(unknown[0], (*RANGE_KEYS, "choices"),
                       "; valid: low, high, step, log, choices", cutoff=0.6)
        raise ConfigError(f"{where}: {key}: unknown distribution key {unknown[0]!r}{hint}")
    if "low" not in body or "high" not in body:
        raise ConfigError(f"{where}: {key}: a range needs low and high (or give choices)")
    if kind not in (int, float):
        what = "takes no number range" if kind is object else f"is a {kind.__name__} key"
        raise ConfigError(f"{where}: {key} {what}: give choices, not a range")
    low, high, step, log = body["low"], body["high"], body.get("step"), body.get("log", False)
    _check_numbers(key, kind, where, low=low, high=high, step=step)
    _check_bounds(key, where, low, high, step, log)
    if kind is int:
        return Param(key, "int", int(low), int(high), int(step) if step else None, log)
    return Param(key, "float", float(low), float(high), float(step) if step else None, log)


def _check_numbers(key: str, kind: type, where: str, **values: Any) -> None:
    """Each given bound is a finite number, an integer for an int field."""
    for name, v in values.items():
        if v is None and name == "step":
            continue
        if not _number(v):
            raise ConfigError(f"{where}: {key}.{name} = {v!r}: must be a number")
        if kind is int and float(v) != int(v):
            raise ConfigError(f"{where}: {key}.{name} = {v!r}: must be an integer ({key} is "
                              "an integer key)")


def _check_bounds(key: str, where: str, low: float, high: float, step: float | None,
                  log: Any) -> None:
    """A non-empty range, a step that fits it, and a log scale only without a step."""
    if not isinstance(log, bool):
        raise ConfigError(f"{where}: {key}.log = {log!r}: must be true or false")
    if not low < high:
        raise ConfigError(f"{where}: {key}: empty range low = {low!r} >= high = {high!r}")
    if step is not None and (step <= 0 or step > high - low):
        raise ConfigError(f"{where}: {key}.step = {step!r}: must be in (0, high - low]")
    if step is not None and log:
        raise ConfigError(f"{where}: {key}: step and log cannot be combined")
    if log and low <= 0:
        raise ConfigError(f"{where}: {key}: log range needs low > 0, got {low!r}")


def _check_values(base: Mapping[str, Any], p: Param, where: str) -> None:
    """Every choice and both ends of a range must give a valid experiment."""
    values = list(p.choices) if p.kind == "categorical" else [p.low, p.high]
    for v in values:
        raw = json.loads(json.dumps(base))
        section, _, name = p.key.partition(".")
        if name:
            raw.setdefault(section, {})
            raw[section] = dict(raw[section] or {}) | {name: v}
        else:
            raw[section] = v
        try:
            ExperimentConfig.from_mapping(raw, source=where)
        except ConfigError as exc:
            raise ConfigError(f"{where}: {p.key} = {v!r} gives an invalid experiment: "
                              f"{exc.problems[0].removeprefix(where + ': ')}") from None


def parse_space(raw: Any, base: Mapping[str, Any], source: str = "<space>") -> Space:
    """Validate a parsed space mapping against the schema and the base experiment ``base``
    (its raw mapping); every problem is one line of one ``ConfigError``, as for an
    experiment file."""
    if not isinstance(raw, Mapping) or not raw:
        raise ConfigError(f"{source}: the file must hold {SPACE_HOLDS}")
    kinds = _field_kinds()
    params, problems, also = [], [], ()
    for key, body in raw.items():
        try:
            params.append(_param(str(key), body, kinds, base, source))
        except ConfigError as exc:
            problems += exc.problems
            also += exc.also
    if problems:
        raise ConfigError(problems, also=also)
    return Space(tuple(params), source)


def _param(key: str, body: Any, kinds: dict[str, type], base: Mapping[str, Any],
           source: str) -> Param:
    """One searched key of a space file, checked against the schema and ``base``."""
    if key in ("name", "seed"):
        raise ConfigError(f"{source}: {key}: cannot be searched (each trial trains every "
                          "seed listed by seeds)", also=("seeds",))
    if key.startswith(SB3_SECTION + "."):
        kinds[key] = _sb3_kind(base, key, source)
    if key not in kinds:
        cutoff = 0.5 if "." not in key and key not in TOP_LEVEL else 0.6
        tail = suggest(key, kinds, " (keys are section.key, see forcerl validate "
                       "--explain)", cutoff=cutoff)
        raise ConfigError(f"{source}: unknown key {key}{tail}")
    p = _parse_param(key, kinds[key], body, source)
    _check_values(base, p, source)
    return p


def load_space(path: str | Path, base: Mapping[str, Any]) -> Space:
    """Read and validate a space file (see the module docstring)."""
    path = Path(path)
    return parse_space(read_yaml(path, SPACE_HOLDS, kind="space file"), base, str(path))
