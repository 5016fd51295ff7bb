"""The whole experiment, ``ExperimentConfig``: its top-level keys, the rules that tie
sections together, its export and its fingerprint (``docs/experiments.md``).

``ExperimentConfig.from_mapping`` is the constructor from raw data; it collects every
problem (unknown keys with the nearest valid key, wrong types, out-of-range values,
cross-field rules) and raises one ``ConfigError`` listing them all, one line each.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, fields
from typing import Any

import yaml

from forcerl_cli.config.fields import (
    MAX_INT,
    Factor,
    checked,
    coerce,
    field_types,
    name_problem,
)
from forcerl_cli.config.sections import (
    FINGERPRINT_LEARNING_KEYS,
    FINGERPRINT_SECTIONS,
    FROZEN,
    SB3_SECTION,
    SECTIONS,
    TOP_LEVEL,
    ArmParams,
    ControlParams,
    EpisodeParams,
    EvaluationParams,
    LearningParams,
    PerturbationParams,
    SimParams,
    WallParams,
)
from forcerl_cli.errors import ConfigError, suggest


@dataclass(**FROZEN)
class ExperimentConfig:
    """A whole experiment: what ``forcerl train`` reads."""

    name: str = "experiment"
    seed: int = 0
    arm: ArmParams = field(default_factory=ArmParams)
    wall: WallParams = field(default_factory=WallParams)
    control: ControlParams = field(default_factory=ControlParams)
    simulation: SimParams = field(default_factory=SimParams)
    learning: LearningParams = field(default_factory=LearningParams)
    episodes: EpisodeParams = field(default_factory=EpisodeParams)
    evaluation: EvaluationParams = field(default_factory=EvaluationParams)
    perturbation: PerturbationParams = field(default_factory=PerturbationParams)
    sb3: dict[str, Any] = field(default_factory=dict)
    """hyperparameters of an SB3 learner (constructor keywords), defaults filled in"""

    def __post_init__(self) -> None:
        problems = config_problems(self, SECTIONS)
        if problems:
            raise ConfigError(problems)

    # -- construction -------------------------------------------------------------------
    @classmethod
    def from_mapping(cls, raw: Mapping[str, Any], source: str = "<config>") -> ExperimentConfig:
        """Validate ``raw`` (a parsed YAML mapping) and build the frozen config."""
        def sb3_for(kwargs: dict[str, Any]) -> dict[str, Any]:
            from forcerl_cli import sb3_params

            algorithm = kwargs.get("learning", LearningParams()).algorithm
            return sb3_params.resolve(algorithm, kwargs.get("sb3", {}), source)

        return config_from_mapping(cls, raw, source, SECTIONS, sb3_for)

    def cross_field_problems(self) -> list[str]:
        """Rules that tie several fields together."""
        return [*_arm_wall_problems(self), *_simulation_problems(self),
                *_learning_problems(self), *perturbation_problems(self)]

    # -- export -------------------------------------------------------------------------
    def to_mapping(self) -> dict[str, Any]:
        """Plain nested dict; ``from_mapping(to_mapping())`` round-trips."""
        m = dataclasses.asdict(self)
        m["perturbation"] = {k: v.as_yaml() if isinstance(v, Factor) else v
                             for k, v in m["perturbation"].items()}
        return m

    def to_yaml(self) -> str:
        return yaml.safe_dump(self.to_mapping(), sort_keys=False)

    def fingerprint(self) -> str:
        """Hash of everything that decides what a Q-table entry means."""
        m = self.to_mapping()
        key = {s: m[s] for s in FINGERPRINT_SECTIONS}
        del key["simulation"]["engine"]  # a table means the same on either engine
        key["learning"] = {k: m["learning"][k] for k in FINGERPRINT_LEARNING_KEYS}
        blob = json.dumps(key, sort_keys=True).encode()
        return hashlib.sha256(blob).hexdigest()[:16]

    @property
    def position_bins(self) -> int:
        """Bins per axis of the position part of the state (q1 and q2, or tool x and y)."""
        lr = self.learning
        if lr.state == "tool_position":
            return math.ceil(2 * self.arm.reach / lr.tool_bin_width - 1e-9) + 2
        return lr.n_bins

    @property
    def tool_grid_origin(self) -> tuple[float, float]:
        """Lower-left corner (x0, y0) of the tool-position grid [m].

        x0 = y0 = -(reach + w/2) - U w per axis, U ~ U(0, 1) from a generator seeded by
        ``seed`` alone (not the training stream), so the grid covers the workspace and its
        lines fall at a random place relative to the wall: the bins carry no wall knowledge.
        """
        import numpy as np

        w = self.learning.tool_bin_width
        u = np.random.Generator(np.random.PCG64([self.seed, 0x7001])).random(2)
        base = -(self.arm.reach + w / 2)
        return float(base - u[0] * w), float(base - u[1] * w)

    @property
    def n_states(self) -> int:
        nv = self.learning.velocity_bins
        return self.position_bins**2 * (nv * nv if nv else 1)

    @property
    def table_shape(self) -> tuple[int, ...]:
        """Shape of the Q-table: (bins, bins[, velocity_bins, velocity_bins], n_actions)."""
        lr, n = self.learning, self.position_bins
        vel = (lr.velocity_bins, lr.velocity_bins) if lr.velocity_bins else ()
        return (n, n, *vel, self.control.n_actions)




VALID_KEYS = (*TOP_LEVEL, *SECTIONS, SB3_SECTION)
"""the top-level keys of an experiment file"""


def config_problems(cfg: Any, sections: Mapping[str, type]) -> list[str]:
    """The problems of a whole config, planar or spatial: its name, its seed and its sections'
    types, then (when those hold) its ``cross_field_problems``."""
    problems = []
    why = name_problem(cfg.name)
    if why:
        problems.append(f"name = {cfg.name!r}: {why}")
    if (isinstance(cfg.seed, bool) or not isinstance(cfg.seed, int)
            or not 0 <= cfg.seed < MAX_INT):
        problems.append(f"seed = {cfg.seed!r}: must be an integer in [0, 2^62)")
    for key, cls in sections.items():
        if not isinstance(getattr(cfg, key), cls):
            problems.append(f"{key} = {getattr(cfg, key)!r}: must be a {cls.__name__}")
    return problems or cfg.cross_field_problems()


def config_from_mapping(cls: type, raw: Mapping[str, Any], source: str,
                        sections: Mapping[str, type],
                        sb3_for: Callable[[dict[str, Any]], dict[str, Any]]) -> Any:
    """The config ``cls`` (of the file sections ``sections``) from a parsed YAML mapping:
    every problem of the file at once, one line each; ``sb3_for(kwargs)`` resolves the sb3
    section once the learning section is known."""
    if not isinstance(raw, Mapping):
        raise ConfigError(f"{source}: the file must hold a mapping of sections, got {raw!r}")
    problems: list[str] = []
    kwargs: dict[str, Any] = {}
    for key, value in raw.items():
        problem = _take(key, value, source, kwargs, sections)
        problems += [] if problem is None else [f"{source}: {p}" for p in problem]
    if problems:
        raise ConfigError(problems)
    if "sb3" in kwargs or "learning" in kwargs:
        kwargs["sb3"] = sb3_for(kwargs)
    try:
        return cls(**kwargs)
    except ConfigError as exc:  # the cross-field rules
        raise ConfigError([f"{source}: {p}" for p in exc.problems]) from None


def _take(key: str, value: Any, source: str, kwargs: dict[str, Any],
          sections: Mapping[str, type] = SECTIONS) -> list[str] | None:
    """Put the top-level ``key`` of a file into ``kwargs``; else its problems (without the
    ``source`` prefix: the caller adds it)."""
    valid = (*TOP_LEVEL, *sections, SB3_SECTION)
    if key not in valid:
        return [f"unknown key {key!r}{suggest(key, valid)}"]
    if key == "name":
        why = name_problem(value)
        if why:
            return [f"name = {value!r}: {why}"]
    elif key == SB3_SECTION:
        if value is not None and not isinstance(value, Mapping):
            return [f"sb3 = {value!r}: must be a mapping of hyperparameters"]
        value = dict(value or {})
    elif key == "seed":
        seed = coerce(int, value)
        if seed is None or not 0 <= seed < MAX_INT:
            return [f"seed = {value!r}: must be an integer >= 0 and < 2^62"]
        value = seed
    else:
        problems: list[str] = []
        value = build_section(sections[key], key, value, source, problems)
        if value is None:
            return [p.removeprefix(f"{source}: ") for p in problems]
    kwargs[key] = value
    return None


def build_section(cls: type, name: str, raw: Any, source: str, problems: list[str]) -> Any:
    """The section ``cls`` from the file's mapping ``raw``, or None with its problems
    appended (unknown keys with the nearest valid key, each value ``fields.checked``)."""
    if raw is None:
        raw = {}
    if not isinstance(raw, Mapping):
        problems.append(f"{source}: {name} = {raw!r}: must be a mapping of keys")
        return None
    hints = field_types(cls)
    names = [f.name for f in fields(cls)]
    kwargs = {}
    before = len(problems)
    for key, value in raw.items():
        if key not in names:
            problems.append(f"{source}: unknown key {name}.{key}{suggest(key, names)}")
            continue
        meta = cls.__dataclass_fields__[key].metadata
        v, problem = checked(name, key, value, hints[key], meta)
        if problem:
            problems.append(f"{source}: {problem}")
            continue
        kwargs[key] = v
    if len(problems) > before:
        return None
    return cls(**kwargs)



def _arm_wall_problems(cfg: ExperimentConfig) -> list[str]:
    arm, wall, ep = cfg.arm, cfg.wall, cfg.episodes
    out = []
    if arm.lc1 > arm.l1:
        out.append(f"arm.lc1 = {arm.lc1!r}: must be <= arm.l1 = {arm.l1!r} [m]")
    if arm.lc2 > arm.l2:
        out.append(f"arm.lc2 = {arm.lc2!r}: must be <= arm.l2 = {arm.l2!r} [m]")
    if wall.x2 <= wall.x1:
        out.append(f"wall.x2 = {wall.x2!r}: must be > wall.x1 = {wall.x1!r} [m]")
    if wall.x1 <= 0:
        out.append(f"wall.x1 = {wall.x1!r}: must be > 0 (the wall stands in +x) [m]")
    if wall.x2 >= arm.reach:
        out.append(
            f"wall.x2 = {wall.x2!r}: the arm cannot reach the recess floor; must be < "
            f"arm.l1 + arm.l2 = {arm.reach!r} [m]"
        )
    if not -arm.reach < ep.start_x_min < wall.x1:
        out.append(
            f"episodes.start_x_min = {ep.start_x_min!r}: the start range "
            f"[start_x_min, wall.x1) must lie in front of the wall; must be in "
            f"(-{arm.reach!r}, {wall.x1!r}) [m]"
        )
    elif not out:
        out.extend(p for p in [start_region_problem(cfg)] if p)
    return out


START_REGION_GRID = 512  # arm angles per joint of the acceptance estimate (262,144 poses)
MIN_START_ACCEPTANCE = 1e-4
"""the smallest share of random arm angles that must land in the start region: about 10^4
draws per start at most, far inside the kernel's 10^6 (``kernels.MAX_START_TRIES``)"""


START_REGION_COARSE = 64  # a first, coarse grid (4,096 poses): enough for a wide region
"""a domain-randomised run validates one effective config per episode, each with its own
wall position and tilt (no cache hit): the coarse grid keeps that check well under 1 ms"""


def _start_share(l1: float, l2: float, x1: float, x_min: float, tilt: float) -> float:
    """The share of arm angles whose tool lies in [x_min, x1) (wall frame): on the coarse
    grid when that share is far above ``MIN_START_ACCEPTANCE`` (100 times), else on the
    fine grid."""
    coarse = _grid_share(l1, l2, x1, x_min, tilt, START_REGION_COARSE)
    if coarse >= 100.0 * MIN_START_ACCEPTANCE:
        return coarse
    return _grid_share(l1, l2, x1, x_min, tilt, START_REGION_GRID)


@functools.lru_cache(maxsize=256)
def _grid_share(l1: float, l2: float, x1: float, x_min: float, tilt: float, n: int) -> float:
    """The share of an n x n grid of arm angles whose tool lies in [x_min, x1) (wall frame)."""
    import numpy as np

    q = math.pi - 2.0 * math.pi * (np.arange(n) + 0.5) / n
    q1, q2 = q[:, None], q[None, :]
    x = l1 * np.cos(q1) + l2 * np.cos(q1 + q2)
    y = l1 * np.sin(q1) + l2 * np.sin(q1 + q2)
    u = x1 + math.cos(tilt) * (x - x1) + math.sin(tilt) * y
    return float(np.count_nonzero((x_min <= x) & (u < x1))) / (n * n)


def start_region_problem(cfg: ExperimentConfig) -> str | None:
    """Why random starts cannot be drawn in ``[episodes.start_x_min, wall.x1)`` (None: they
    can): the share of arm angles landing there, measured on a fixed grid of the angles
    the sampler draws (``task.sample_start``: q = pi - 2 pi U, the wall tilted by
    ``perturbation.wall_tilt``'s low end), is below ``MIN_START_ACCEPTANCE``.  A valid but
    almost empty region (start_x_min = 0.5999999999999 below x1 = 0.6) would otherwise be
    sampled forever."""
    arm, wall, ep = cfg.arm, cfg.wall, cfg.episodes
    x1 = wall.x1 + min(0.0, cfg.perturbation.wall_x_offset.lo)  # the nearest wall drawn
    if x1 <= ep.start_x_min:
        return None  # perturbation_problems says so
    share = _start_share(arm.l1, arm.l2, x1, ep.start_x_min,
                         math.radians(cfg.perturbation.wall_tilt.lo))
    if share >= MIN_START_ACCEPTANCE:
        return None
    return (f"episodes.start_x_min = {ep.start_x_min!r}: the start region [start_x_min, "
            f"{'wall.x1' if x1 == wall.x1 else 'wall.x1 + perturbation.wall_x_offset'} = "
            f"{x1!r}) is too small to sample ({share:.1e} of random arm "
            f"angles land in it, at least {MIN_START_ACCEPTANCE:g} needed); lower "
            "episodes.start_x_min")


def _simulation_problems(cfg: ExperimentConfig) -> list[str]:
    sim = cfg.simulation
    out = []
    n = sim.step_duration / sim.dt
    if abs(n - round(n)) > 1e-9 * max(1.0, n) or round(n) < 1:
        out.append(
            f"simulation.dt = {sim.dt!r}: must divide simulation.step_duration = "
            f"{sim.step_duration!r} into a whole number of substeps"
        )
    if sim.engine == "mujoco" and sim.integrator != "semi_implicit_euler":
        out.append(f"simulation.integrator = {sim.integrator!r}: the mujoco engine steps "
                   "semi_implicit_euler only (MuJoCo's Euler); use simulation.engine=native")
    if sim.success_hold < sim.dt:
        out.append(f"simulation.success_hold = {sim.success_hold!r}: must be >= "
                   f"simulation.dt = {sim.dt!r} [s]")
    return out


def _learning_problems(cfg: ExperimentConfig) -> list[str]:
    lr, sim = cfg.learning, cfg.simulation
    from forcerl_cli.sb3_params import action_problem

    why = action_problem(lr.algorithm, "discrete", spatial=False)  # SAC, TD3: none here
    out = [] if why is None else [why]
    if lr.velocity_bins == 1:
        out.append("learning.velocity_bins = 1: must be 0 (off) or >= 2")
    if lr.success_credit == "hold_start" and (lr.terminal not in ("terminal", "absorb")
                                              or sim.engine != "native"):
        out.append(f"learning.success_credit = 'hold_start': needs learning.terminal terminal "
                   f"or absorb (got {lr.terminal!r}) and simulation.engine native (got "
                   f"{sim.engine!r})")
    if lr.epsilon_decay > 0 and lr.epsilon_min > lr.epsilon:
        out.append(f"learning.epsilon_min = {lr.epsilon_min!r}: must be <= "
                   f"learning.epsilon = {lr.epsilon!r}")
    if cfg.evaluation.duration < sim.step_duration:
        out.append(f"evaluation.duration = {cfg.evaluation.duration!r}: must be >= "
                   f"simulation.step_duration = {sim.step_duration!r} [s]")
    gamma = cfg.sb3.get("gamma", lr.gamma)
    if lr.reward != "furthest_x" and gamma != lr.gamma:
        out.append(f"sb3.gamma = {gamma!r}: must be learning.gamma = {lr.gamma!r}, the "
                   f"discount of learning.reward = {lr.reward!r} (set both)")
    return out


def perturbation_problems(cfg: Any) -> list[str]:
    """Rules tying the perturbation to the rest of the experiment (one line each)."""
    pt, w, sim, arm = cfg.perturbation, cfg.wall, cfg.simulation, cfg.arm
    out = []
    for end in (pt.delay.lo, pt.delay.hi):
        n = end / 1000.0 / sim.dt
        if abs(n - round(n)) > 1e-9 * max(1.0, n):
            out.append(f"perturbation.delay = {pt.delay.as_yaml()!r}: {end:g} ms is not a "
                       f"multiple of simulation.dt = {sim.dt * 1000:g} ms")
            break
        if end / 1000.0 > sim.step_duration + 1e-12:
            out.append(f"perturbation.delay = {pt.delay.as_yaml()!r}: must be <= "
                       f"simulation.step_duration = {sim.step_duration * 1000:g} ms")
            break
    x_min = cfg.episodes.start_x_min
    if w.x2 + pt.wall_x_offset.hi >= arm.reach:
        out.append(f"perturbation.wall_x_offset = {pt.wall_x_offset.as_yaml()!r}: moves the "
                   f"recess floor out of reach; wall.x2 + offset must be < {arm.reach:g} m")
    elif w.x1 + pt.wall_x_offset.lo <= x_min:
        out.append(f"perturbation.wall_x_offset = {pt.wall_x_offset.as_yaml()!r}: moves stage "
                   f"1 onto the start region; wall.x1 + offset must be > episodes.start_x_min "
                   f"= {x_min:g} m")
    else:
        # the tilted stage-1 line, through (x1', 0), must not cross the start region's near
        # edge x = start_x_min within the arm's reach
        tilt = math.radians(max(abs(pt.wall_tilt.lo), abs(pt.wall_tilt.hi)))
        y_max = math.sqrt(max(0.0, arm.reach**2 - x_min**2))
        x1 = w.x1 + pt.wall_x_offset.lo
        cut = (x_min - x1) * math.cos(tilt) + y_max * abs(math.sin(tilt))
        if cut >= 0.0 or tilt >= math.pi / 2:
            out.append(f"perturbation.wall_tilt = {pt.wall_tilt.as_yaml()!r}: the tilted wall "
                       f"cuts into the start region x >= episodes.start_x_min = {x_min:g} m; "
                       f"must be below {math.degrees(math.atan2(x1 - x_min, y_max)):.1f} deg "
                       "here")
    return out
