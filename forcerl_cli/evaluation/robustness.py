"""Robustness: a learned policy under a suite of perturbations (docs/perturbations.md).

A suite names perturbation factors (keys of the ``perturbation`` section) and, for each, the
levels to test, and named combinations: several factors, each at one level, tested as one
condition.  ``evaluate_suite`` runs the usual test simulation (starts from
``evaluation.seed``, ``evaluation.starts`` of them, ``evaluation.duration``) nominal, once
per level of each factor (the other factors nominal), once per combination (its factors at
their levels, the others nominal), and once with every factor at once (each start draws
every factor uniformly between its lowest and highest level).  Every level is checked
against the experiment (``check_suite``: the ranges of ``config.PerturbationParams``).
Each start lies in front of the wall of its condition (moved, tilted), the one wall every
evaluation path tests (``sim.simulation.inside_wall`` checks the same wall).  Sensor noise
and the "all at once" draws come from a perturbation stream of their own, seeded by the
evaluation seed and the start index, so every policy sees the same perturbed starts and the
same noise.

A policy is anything with ``outcomes(cfg, p_list, starts, streams) -> list[str]``
(``Evaluator``); ``TableEvaluator`` runs a learned guide table through
``sim.compiled.CompiledArm.rollout``.
Other learners plug in by implementing the same protocol.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from forcerl_cli.config import ExperimentConfig, Factor, PerturbationParams, read_yaml
from forcerl_cli.errors import ConfigError, suggest
from forcerl_cli.evaluation.protocol import OUTCOMES
from forcerl_cli.sim import layouts as lay
from forcerl_cli.sim.perturbation import Draw, at_levels, fixed

ALL = "all"
"""the condition with every factor of the suite at once"""
STREAM_TAG = 0x70B
"""mixed into the perturbation stream's seed: [evaluation.seed, STREAM_TAG, start index]"""


# -- suites -----------------------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class Condition:
    """One condition of a suite: ``kind`` nominal, factor (``name`` at ``level``),
    combination (``name``: every factor of ``levels`` at its level at once) or all (every
    factor of the suite drawn per start in the range of its levels)."""

    kind: str
    name: str
    level: float | None = None
    levels: dict[str, float] | None = None


NOMINAL = Condition("nominal", "nominal")


@dataclass(frozen=True, slots=True)
class Suite:
    """Factors and their levels, and named combinations of factors at fixed levels."""

    name: str
    factors: dict[str, tuple[float, ...]]
    combinations: dict[str, dict[str, float]] = dataclasses.field(default_factory=dict)

    def conditions(self) -> list[Condition]:
        """Nominal, every level of every factor, every combination, then all at once (if
        the suite has factors)."""
        out = [NOMINAL] + [Condition("factor", f, v) for f, levels in self.factors.items()
                           for v in levels]
        out += [Condition("combination", name, levels=dict(levels))
                for name, levels in self.combinations.items()]
        return out + ([Condition(ALL, ALL)] if self.factors else [])


def default_suite_path() -> Path:
    return Path(str(resources.files("forcerl_cli") / "suites" / "default.yaml"))


def _factor_names() -> list[str]:
    return [f.name for f in dataclasses.fields(PerturbationParams) if f.type in ("Factor", Factor)]


SUITE_KEYS = ("name", "factors", "combinations")
SUITE_HOLDS = ("a suite: {name: NAME, factors: {perturbation_key: [level, ...], ...}, "
               "combinations: {NAME: {perturbation_key: level, ...}, ...}}")
RESERVED = ("nominal", ALL)
"""condition names a combination cannot take"""


def load_suite(path: str | Path | None = None, names: list[str] | None = None) -> Suite:
    """Read (``config.read_yaml``, the safe loader) and check a suite file (default: the
    suite shipped with forcerl).  ``names``: the factors a suite may name (default: the
    planar experiment's; a spatial one's: ``evaluation.spatial.factor_names``).  The levels'
    ranges are checked against an experiment by ``check_suite``."""
    path = default_suite_path() if path is None else Path(path)
    raw = read_yaml(path, holds=SUITE_HOLDS, kind="suite file")
    factors_raw, combos_raw = raw.get("factors", {}), raw.get("combinations", {})
    if (not isinstance(factors_raw, dict) or not isinstance(combos_raw, dict)
            or not (factors_raw or combos_raw)):
        raise ConfigError(f"{path}: a suite is a mapping with 'factors': "
                          "{perturbation_key: [level, ...], ...} and/or 'combinations': "
                          "{NAME: {perturbation_key: level, ...}, ...}")
    names = _factor_names() if names is None else names
    factors, combinations, problems = {}, {}, []
    for key, levels in factors_raw.items():
        try:
            factors[key] = _levels(path, key, levels, names)
        except ConfigError as exc:
            problems += exc.problems
    for name, levels in combos_raw.items():
        try:
            combinations[name] = _combination(path, name, levels, names)
        except ConfigError as exc:
            problems += exc.problems
    has = "; a suite has " + ", ".join(SUITE_KEYS)
    problems += [f"{path}: unknown key {k!r}{suggest(k, SUITE_KEYS, has)}"
                 for k in sorted(set(raw) - set(SUITE_KEYS))]
    if problems:  # every problem at once, one line each, as for an experiment file
        raise ConfigError(problems)
    return Suite(name=str(raw.get("name", path.stem)), factors=factors,
                 combinations=combinations)


def _unknown_factor(path: Path, where: str, key: Any, names: list[str]) -> ConfigError:
    listing = "; valid: " + ", ".join(names)
    return ConfigError(f"{path}: {where}unknown factor {key!r}"
                       f"{suggest(str(key), names, listing)}")


def _number(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


def _levels(path: Path, key: str, levels: Any, names: list[str]) -> tuple[float, ...]:
    """The levels of factor ``key`` of a suite file, checked."""
    if key not in names:
        raise _unknown_factor(path, "", key, names)
    if not isinstance(levels, list) or not levels or not all(_number(v) for v in levels):
        raise ConfigError(f"{path}: factors.{key} = {levels!r}: must be a list of numbers")
    return tuple(float(v) for v in levels)


def _combination(path: Path, name: Any, levels: Any, names: list[str]) -> dict[str, float]:
    """Combination ``name`` of a suite file: two or more factors, each at one level."""
    where = f"combinations.{name}"
    if not isinstance(name, str) or not name.strip() or name in RESERVED or name in names:
        raise ConfigError(f"{path}: {where}: a combination's name must be a text other than "
                          f"{', '.join(RESERVED)} and the factors' keys")
    if not isinstance(levels, dict) or len(levels) < 2:
        raise ConfigError(f"{path}: {where} = {levels!r}: must map two or more factors to "
                          "one level each, e.g. {wall_tilt: -10, angle_noise: 0.01} (one "
                          "factor alone is a level: list it under factors)")
    problems = [_unknown_factor(path, f"{where}: ", k, names).problems[0]
                for k in levels if k not in names]
    problems += [f"{path}: {where}.{k} = {v!r}: must be one number" for k, v in levels.items()
                 if k in names and not _number(v)]
    if problems:
        raise ConfigError(problems)
    return {k: float(v) for k, v in levels.items()}


def check_suite(cfg: Any, suite: Suite) -> None:
    """Every level, combination and the all-at-once ranges must be a valid perturbation of
    ``cfg`` (its ranges: ``config.PerturbationParams``); every problem at once."""
    problems: list[str] = []
    for condition in suite.conditions():
        if condition.kind == ALL and problems:
            break  # its ranges are the levels': their problems are said once, above
        try:
            condition_config(cfg, suite, condition)
        except ConfigError as exc:
            problems += exc.problems
    if problems:
        raise ConfigError(problems)


def condition_config(cfg: Any, suite: Suite, condition: Condition) -> Any:
    """``cfg`` (an ``ExperimentConfig`` or a ``SpatialConfig``) without its own perturbation,
    under ``condition`` (ALL: every factor of the suite as the range of its levels);
    validated like a config file."""
    base = dataclasses.replace(cfg, perturbation=type(cfg.perturbation)())
    if condition.kind == "nominal":
        return base
    where = f"suite {suite.name}" + {"combination": f": combination {condition.name}",
                                      ALL: ": all at once"}.get(condition.kind, "")
    levels = (condition.levels or {}) if condition.kind == "combination" else {
        condition.name: float(condition.level or 0.0)}
    try:  # the perturbation's own rules, then the rules that tie it to the experiment
        if condition.kind == ALL:
            out = dataclasses.replace(base, perturbation=dataclasses.replace(
                base.perturbation, **{k: Factor((min(v), max(v)))
                                      for k, v in suite.factors.items()}))
        else:
            out = at_levels(base, levels)
    except ConfigError as exc:
        raise ConfigError([f"{where}: {p}" for p in exc.problems]) from None
    return type(cfg).from_mapping(out.to_mapping(), source=where)


# -- policies ---------------------------------------------------------------------------------
class Evaluator(Protocol):
    """What ``evaluate_suite`` needs of a policy."""

    def outcomes(self, cfg: ExperimentConfig, draws: list[Draw], starts: np.ndarray,
                 streams: list[np.random.Generator]) -> list[str]:
        """Outcome (``protocol.OUTCOMES``) of one test per start, start i under draws[i]
        with sensor noise from streams[i]."""
        ...


@dataclass
class TableEvaluator:
    """A learned guide table (greedy policy), run by ``CompiledArm.rollout``."""

    guide: np.ndarray

    def outcomes(self, cfg: ExperimentConfig, draws: list[Draw], starts: np.ndarray,
                 streams: list[np.random.Generator]) -> list[str]:
        from forcerl_cli.sim.compiled import CompiledArm

        guide = np.ascontiguousarray(self.guide, dtype=np.int64).reshape(-1)
        n_sub = round(cfg.evaluation.duration / cfg.simulation.dt)
        every = cfg.evaluation.lookup == "substep"
        out = []
        for d, q, rng in zip(draws, starts, streams, strict=True):
            s = CompiledArm(cfg, d).rollout(q, n_sub, policy=lay.POLICY_GUIDE, rng=rng,
                                            guide=guide, lookup_every_substep=every).summary
            out.append(outcome_of(s.status != lay.OK, s.first_contact, s.recess, s.success))
        return out


@dataclass
class EnvEvaluator:
    """Any policy ``any_policy.evaluate_policy`` accepts (a callable ``obs -> action``, a
    Stable-Baselines3 model, ...), run through the Gymnasium env with the effective config
    of each start's draw.  The env shows the true state: sensor noise is not applied."""

    policy: Any
    observation: str = "discrete"

    def outcomes(self, cfg: ExperimentConfig, draws: list[Draw], starts: np.ndarray,
                 streams: list[np.random.Generator]) -> list[str]:
        from forcerl_cli.evaluation.any_policy import evaluate_policy
        from forcerl_cli.sim.perturbation import effective_config

        out = []
        for d, q in zip(draws, starts, strict=True):
            res = evaluate_policy(effective_config(cfg, d), self.policy,
                                  observation=self.observation, starts=q.reshape(1, 2))
            out.append(res.starts[0].outcome)
        return out


def outcome_of(blown_up: bool, first_contact: int, recess: int, success: int) -> str:
    """The outcome category of one test (the ``protocol`` rules)."""
    if blown_up:
        return "blown_up"
    if success >= 0:
        return "success"
    if recess >= 0:
        return "recess_no_hold"
    return "stage1_only" if first_contact >= 0 else "no_contact"


# -- running ----------------------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class ConditionResult:
    """The outcomes of one condition's ``n`` starts (``factor``: the condition's name)."""

    factor: str
    level: float | None
    n: int
    outcomes: dict[str, int]
    kind: str = "factor"
    levels: dict[str, float] | None = None

    @property
    def successes(self) -> int:
        return self.outcomes.get("success", 0)

    @property
    def rate(self) -> float:
        return self.successes / self.n


def perturbation_streams(cfg: ExperimentConfig, n: int) -> list[np.random.Generator]:
    """One generator per start, the same for every policy and every condition."""
    return [np.random.Generator(np.random.PCG64(np.random.SeedSequence(
        [cfg.evaluation.seed, STREAM_TAG, i]))) for i in range(n)]


def condition_starts(ccfg: ExperimentConfig, streams: list[np.random.Generator]
                     ) -> tuple[list[Draw], np.ndarray]:
    """Draws (one per start, from its stream) and the usual starts of a condition.

    Starts are sampled like ``protocol.evaluation_starts`` (generator seeded by
    ``evaluation.seed``), each in front of the wall its draw gives (moved, tilted:
    ``CompiledArm.sample_start``), the wall every evaluation path then tests.
    """
    from forcerl_cli.sim.compiled import CompiledArm
    from forcerl_cli.sim.perturbation import sample

    randomised = ccfg.perturbation.randomised
    draws = [sample(ccfg, rng) if randomised else fixed(ccfg) for rng in streams]
    rng = np.random.Generator(np.random.PCG64(ccfg.evaluation.seed))
    if not randomised:
        return draws, CompiledArm(ccfg, draws[0]).sample_starts(len(draws), rng)
    return draws, np.array([CompiledArm(ccfg, d).sample_start(rng) for d in draws]
                           ).reshape(-1, 2)


def evaluate_suite(cfg: ExperimentConfig, policy: Evaluator, suite: Suite,
                   progress: Callable[[str, float | None], None] | None = None
                   ) -> list[ConditionResult]:
    """Every condition of ``suite`` (``Suite.conditions``: nominal, one factor at a time,
    the combinations, all at once) for ``policy``."""
    check_suite(cfg, suite)
    n = cfg.evaluation.starts
    results = []
    for condition in suite.conditions():
        ccfg = condition_config(cfg, suite, condition)
        if progress:
            progress(condition.name, condition.level)
        streams = perturbation_streams(cfg, n)
        draws, starts = condition_starts(ccfg, streams)
        outs = policy.outcomes(ccfg, draws, starts, streams)
        counts = {o: outs.count(o) for o in OUTCOMES if outs.count(o)}
        results.append(ConditionResult(condition.name, condition.level, n, counts,
                                       condition.kind, condition.levels))
    return results
