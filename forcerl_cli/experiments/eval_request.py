"""What ``forcerl evaluate`` asks for (``EvalRequest``), typed and checked once, where it
enters the library.

``PolicySpec.parse`` classifies a policy text once (a built-in or Python code);
``checked_start`` turns ``'Q1,Q2'`` into finite angles.  Errors name the request's fields
(``field="start"``); the CLI shows each field as its option (``docs/architecture.md``).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path

from forcerl_cli.config import ExperimentConfig
from forcerl_cli.errors import ConfigError, EvaluationError
from forcerl_cli.evaluation.any_policy import is_python_policy
from forcerl_cli.evaluation.protocol import Policy, parse_policy, parse_start

BUILT_IN = ("greedy", "random", "constant")


@dataclass(frozen=True, slots=True)
class PolicySpec:
    """A policy as asked for: ``kind`` is greedy, random, constant or python (MODULE:ATTR
    or FILE.py:ATTR, ``evaluation.any_policy``); ``text`` is what was given."""

    kind: str
    text: str

    @classmethod
    def parse(cls, text: str) -> PolicySpec:
        """Classify ``text``; a malformed built-in is refused here, before any work."""
        if is_python_policy(text):
            return cls("python", text)
        try:  # the syntax check; the action needs the config's n_actions
            parse_policy(text, 2)
        except EvaluationError as exc:
            raise EvaluationError(str(exc), field="policy") from None
        return cls(text.strip().partition(":")[0], text)

    @property
    def python(self) -> bool:
        return self.kind == "python"

    @property
    def name(self) -> str:
        """The result's name: the built-in's own, or ``module.attr`` for Python code."""
        if not self.python:
            return parse_policy(self.text, 2).name
        module, _, attr = self.text.rpartition(":")
        if module.endswith(".py"):
            module = Path(module).stem
        return f"{module}.{attr}"

    def policy(self, n_actions: int) -> Policy:
        """The ``Policy`` of an arm with ``n_actions`` (Python code: a named placeholder,
        evaluated through the env)."""
        if self.python:
            return Policy(kind=self.name)
        return parse_policy(self.text, n_actions)


@dataclass(frozen=True, slots=True, kw_only=True)
class EvalRequest:
    """The options of ``forcerl evaluate``, typed (None = the config's default)."""

    run_dir: Path | None = None
    experiment: Path | None = None
    policy: PolicySpec | None = None
    """greedy (default for a run), random or constant:ANGLE_DEG (default without a run: 0),
    or with an experiment a Python policy MODULE:ATTR (``evaluation.any_policy``)"""
    observation: str = "discrete"
    """what a Python policy sees: discrete or continuous (``envs.WallPushEnv``)"""
    n_starts: int | None = None
    start: tuple[float, float] | None = None
    """one given start (q1, q2) [rad] (``checked_start``), always traced"""
    duration: float | None = None
    lookup: str | None = None
    baselines: bool = False
    hold_force: float | None = None
    name: str | None = None
    out_dir: Path | None = None
    """where eval/<name>/ goes without a run (default: nowhere)"""
    trace: tuple[int, ...] | str = ()
    """starts whose full record is kept (a single --start is always traced)"""
    allow_mixed_budgets: bool = False
    """average a seed group whose seeds trained different numbers of episodes"""
    trace_file: bool = False
    """write ``eval.mcap`` beside the summary (in the current folder without one), start by
    start while the starts are simulated (``io.trace_sinks.EvalTraceWriter``); a seed
    group's trace is left to the caller (``write_eval_trace`` of the results)"""
    command: str = ""
    """the command line recorded in the trace"""
    trust_pickles: bool = False
    """load an older SB3 run's ``model.zip`` (pickles: runs code from the file;
    ``learners.sb3_files``)"""
    engine: str | None = None
    """the physics engine to test on, native or mujoco (None: the run's own; ``on_engine``):
    a policy trained on one engine tested on the other (docs/engines.md)"""


def on_engine(cfg: ExperimentConfig, engine: str | None) -> ExperimentConfig:
    """``cfg`` simulated on ``engine`` (``simulation.engine``; None keeps its own), checked
    as the config checks it (a known engine, installed)."""
    if engine is None or engine == cfg.simulation.engine:
        return cfg
    try:
        return dataclasses.replace(cfg, simulation=dataclasses.replace(cfg.simulation,
                                                                       engine=engine))
    except ConfigError as exc:
        raise EvaluationError("; ".join(p.removeprefix("simulation.") for p in exc.problems),
                              field="engine") from None


def checked_start(text: str) -> tuple[float, float]:
    """``'Q1,Q2'`` -> (q1, q2) [rad], refusing NaN and infinities."""
    try:
        start = parse_start(text)
    except EvaluationError as exc:
        raise EvaluationError(str(exc), field="start") from None
    if not all(math.isfinite(v) for v in start):
        raise EvaluationError(f"start {text!r}: the angles must be finite numbers [rad]",
                              field="start")
    return start


def finite_option(field: str, value: float | None, unit: str) -> None:
    """Refuse a non-finite number for ``field`` (None: the config's default)."""
    if value is not None and not math.isfinite(value):
        raise EvaluationError(f"{field} {value!r}: must be a finite number [{unit}]",
                              field=field)
