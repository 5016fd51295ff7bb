"""Robustness: a learned policy under a suite of perturbations (docs/perturbations.md).

A suite names perturbation factors (keys of the ``perturbation`` section) and, for each, the
levels to test.  ``evaluate_suite`` runs the usual test simulation (starts from
``evaluation.seed``, ``evaluation.starts`` of them, ``evaluation.duration``) once per level of
each factor, the other factors nominal, and once with every factor at once (each start
draws every factor uniformly between its lowest and highest level).  Sensor noise and the
"all at once" draws come from a perturbation stream of their own, seeded by the evaluation
seed and the start index, so every policy sees the same perturbed starts and the same noise.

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
from forcerl_cli.evaluation.stats import wilson_interval
from forcerl_cli.sim import layouts as lay
from forcerl_cli.sim.perturbation import Draw, at_levels, fixed

ALL = "all"
"""the condition with every factor of the suite at once"""
STREAM_TAG = 0x70B
"""mixed into the perturbation stream's seed: [evaluation.seed, STREAM_TAG, start index]"""


# -- suites -----------------------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class Suite:
    """Factors and their levels; ``labels`` maps a factor to a display name and unit."""

    name: str
    factors: dict[str, tuple[float, ...]]

    def conditions(self) -> list[tuple[str, float | None]]:
        """(factor, level) for every level of every factor, then (ALL, None)."""
        out: list[tuple[str, float | None]] = [(f, v) for f, levels in self.factors.items()
                                               for v in levels]
        return out + [(ALL, None)]


def default_suite_path() -> Path:
    return Path(str(resources.files("forcerl_cli") / "suites" / "default.yaml"))


def _factor_names() -> list[str]:
    return [f.name for f in dataclasses.fields(PerturbationParams) if f.type in ("Factor", Factor)]


SUITE_KEYS = ("name", "factors")
SUITE_HOLDS = "a suite: {name: NAME, factors: {perturbation_key: [level, ...], ...}}"


def load_suite(path: str | Path | None = None) -> Suite:
    """Read (``config.read_yaml``, the safe loader) and check a suite file (default: the
    suite shipped with forcerl)."""
    path = default_suite_path() if path is None else Path(path)
    raw = read_yaml(path, holds=SUITE_HOLDS, kind="suite file")
    if not isinstance(raw.get("factors"), dict) or not raw["factors"]:
        raise ConfigError(f"{path}: a suite is a mapping with 'factors': "
                          "{perturbation_key: [level, ...], ...}")
    names = _factor_names()
    factors, problems = {}, []
    for key, levels in raw["factors"].items():
        try:
            factors[key] = _levels(path, key, levels, names)
        except ConfigError as exc:
            problems += exc.problems
    has = "; a suite has name and factors"
    problems += [f"{path}: unknown key {k!r}{suggest(k, SUITE_KEYS, has)}"
                 for k in sorted(set(raw) - set(SUITE_KEYS))]
    if problems:  # every problem at once, one line each, as for an experiment file
        raise ConfigError(problems)
    return Suite(name=str(raw.get("name", path.stem)), factors=factors)


def _levels(path: Path, key: str, levels: Any, names: list[str]) -> tuple[float, ...]:
    """The levels of factor ``key`` of a suite file, checked."""
    if key not in names:
        listing = "; valid: " + ", ".join(names)
        raise ConfigError(f"{path}: unknown factor {key!r}{suggest(key, names, listing)}")
    if not isinstance(levels, list) or not levels or not all(
            isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)
            for v in levels):
        raise ConfigError(f"{path}: factors.{key} = {levels!r}: must be a list of numbers")
    return tuple(float(v) for v in levels)


def check_suite(cfg: ExperimentConfig, suite: Suite) -> None:
    """Every level (and the all-at-once ranges) must be a valid perturbation of ``cfg``."""
    for factor, level in suite.conditions():
        condition_config(cfg, suite, factor, level)


def condition_config(cfg: ExperimentConfig, suite: Suite, factor: str,
                     level: float | None) -> ExperimentConfig:
    """``cfg`` without its own perturbation, with ``factor`` at ``level`` (ALL: every factor
    of the suite as the range of its levels); validated like a config file."""
    base = dataclasses.replace(cfg, perturbation=PerturbationParams())
    if factor == ALL:
        pt = dataclasses.replace(base.perturbation, **{
            k: Factor((min(v), max(v))) for k, v in suite.factors.items()})
        out = dataclasses.replace(base, perturbation=pt)
    else:
        out = at_levels(base, {factor: float(level)})
    where = f"suite {suite.name}: {factor}" + ("" if level is None else f" = {level:g}")
    return ExperimentConfig.from_mapping(out.to_mapping(), source=where)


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
    factor: str
    level: float | None
    n: int
    outcomes: dict[str, int]

    @property
    def successes(self) -> int:
        return self.outcomes.get("success", 0)

    @property
    def rate(self) -> float:
        return self.successes / self.n

    def row(self) -> dict[str, Any]:
        lo, hi = wilson_interval(self.successes, self.n)
        return {"factor": self.factor, "level": self.level, "starts": self.n,
                "successes": self.successes, "success_rate": self.rate,
                "ci95": [lo, hi], "outcomes": dict(self.outcomes)}


def perturbation_streams(cfg: ExperimentConfig, n: int) -> list[np.random.Generator]:
    """One generator per start, the same for every policy and every condition."""
    return [np.random.Generator(np.random.PCG64(np.random.SeedSequence(
        [cfg.evaluation.seed, STREAM_TAG, i]))) for i in range(n)]


def condition_starts(ccfg: ExperimentConfig, streams: list[np.random.Generator]
                     ) -> tuple[list[Draw], np.ndarray]:
    """Draws (one per start, from its stream) and the usual starts of a condition.

    Starts are sampled like ``protocol.evaluation_starts`` (generator seeded by
    ``evaluation.seed``), each in front of the wall its draw gives.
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
    """Every condition of ``suite`` (one factor at a time, then all at once) for ``policy``."""
    check_suite(cfg, suite)
    n = cfg.evaluation.starts
    results = []
    for factor, level in [(None, None)] + suite.conditions():
        if factor is None:  # nominal
            ccfg = dataclasses.replace(cfg, perturbation=PerturbationParams())
            name: str = "nominal"
        else:
            ccfg = condition_config(cfg, suite, factor, level)
            name = factor
        if progress:
            progress(name, level)
        streams = perturbation_streams(cfg, n)
        draws, starts = condition_starts(ccfg, streams)
        outs = policy.outcomes(ccfg, draws, starts, streams)
        counts = {o: outs.count(o) for o in OUTCOMES if outs.count(o)}
        results.append(ConditionResult(name, level, n, counts))
    return results


def format_table(rows: dict[str, list[ConditionResult]]) -> str:
    """Success per condition, one column per policy (or run)."""
    names = list(rows)
    first = rows[names[0]]
    head = "| condition | " + " | ".join(names) + " |"
    lines = [head, "|---|" + "---|" * len(names)]
    for i, c in enumerate(first):
        label = c.factor if c.level is None else f"{c.factor} = {c.level:g}"
        cells = []
        for name in names:
            r = rows[name][i]
            lo, hi = wilson_interval(r.successes, r.n)
            cells.append(f"{100 * r.rate:.1f} % ({100 * lo:.0f}-{100 * hi:.0f})")
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return "\n".join(lines)
