"""Experiment configuration: frozen dataclasses built from YAML, strictly validated.

An experiment file has the sections ``arm``, ``wall``, ``control``, ``simulation``,
``learning``, ``episodes`` and ``evaluation`` plus the top-level keys ``name`` and ``seed``.
Every field carries its documentation, unit and allowed range in its metadata, so that
``forcerl validate --explain`` and the error messages are generated from one place.

Every section validates itself on construction (``__post_init__``: types, choices,
ranges; ``ExperimentConfig`` adds the cross-field rules), so a config built in Python, or
changed with ``dataclasses.replace``, is checked as strictly as a file.
``ExperimentConfig.from_mapping`` is the constructor from raw data; it collects every
problem (unknown keys with the nearest valid key, wrong types, out-of-range values,
cross-field rules) and raises one ``ConfigError`` listing them all, one line each.
"""

from __future__ import annotations

import dataclasses
import difflib
import functools
import hashlib
import json
import math
import re
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field, fields
from importlib import resources
from pathlib import Path
from typing import Any, get_type_hints

import yaml

from forcerl_cli import safe_yaml
from forcerl_cli.errors import ConfigError

Check = tuple[Callable[[Any], bool], str]


def _f(default: Any, doc: str, check: Check | None = None, choices: tuple[str, ...] = ()) -> Any:
    """A documented config field; ``check`` is (predicate, 'what is allowed')."""
    return field(default=default, metadata={"doc": doc, "check": check, "choices": choices})


POS: Check = (lambda v: v > 0, "must be > 0")
NONNEG: Check = (lambda v: v >= 0, "must be >= 0")
UNIT_OPEN_CLOSED: Check = (lambda v: 0 < v <= 1, "must be in (0, 1]")
UNIT_CLOSED_OPEN: Check = (lambda v: 0 <= v < 1, "must be in [0, 1)")
UNIT_CLOSED: Check = (lambda v: 0 <= v <= 1, "must be in [0, 1]")
AT_LEAST_2: Check = (lambda v: v >= 2, "must be >= 2")
AT_LEAST_1: Check = (lambda v: v >= 1, "must be >= 1")

_FROZEN = {"frozen": True, "slots": True, "kw_only": True}


@functools.cache
def field_types(cls: type) -> dict[str, Any]:
    """The resolved annotation of each field of a config section (resolved once per class:
    ``typing.get_type_hints`` costs more than the rest of a section's validation)."""
    return get_type_hints(cls)


class _Section:
    """Validation on construction for a config section (a frozen dataclass)."""

    __slots__ = ()

    def __post_init__(self) -> None:
        name = _SECTION_NAME.get(type(self), type(self).__name__)
        problems = []
        hints = field_types(type(self))
        for f in fields(self):  # type: ignore[arg-type]
            value = getattr(self, f.name)
            kind = hints[f.name]
            v = _coerce(kind, value) if not isinstance(value, str) or kind is str else None
            if v is None or (kind is float and not math.isfinite(v)):
                problems.append(f"{name}.{f.name} = {value!r}: must be {_TYPE_WORD[kind]}")
                continue
            if v is not value:  # an int given for a float field
                object.__setattr__(self, f.name, v)
            problem = _value_problem(name, f.name, value, v, f.metadata)
            if problem:
                problems.append(problem)
        if problems:
            raise ConfigError(problems)


@dataclass(**_FROZEN)
class ArmParams(_Section):
    """The 2-link planar elbow manipulator (thesis Table 3.1 by default)."""

    m1: float = _f(17.9, "link 1 mass, elbow motor included [kg]", POS)
    I1: float = _f(0.54, "link 1 inertia about its centre of mass [kg m^2]", NONNEG)
    J1: float = _f(0.167, "motor 1 rotor inertia [kg m^2]", NONNEG)
    l1: float = _f(0.40, "link 1 length, joint to joint [m]", POS)
    lc1: float = _f(0.277, "link 1 centre-of-mass distance from joint 1 [m]", POS)
    B1: float = _f(3.0, "joint 1 viscous friction [N m s/rad]", NONNEG)
    Fc1: float = _f(0.0, "joint 1 Coulomb friction torque [N m] (smoothed by tanh)", NONNEG)
    m2: float = _f(3.25, "link 2 mass [kg]", POS)
    I2: float = _f(0.04, "link 2 inertia about its centre of mass [kg m^2]", NONNEG)
    J2: float = _f(0.019, "motor 2 rotor inertia [kg m^2]", NONNEG)
    l2: float = _f(0.28, "link 2 length, joint to tool centre [m]", POS)
    lc2: float = _f(0.09, "link 2 centre-of-mass distance from joint 2 [m]", POS)
    B2: float = _f(0.6, "joint 2 viscous friction [N m s/rad]", NONNEG)
    Fc2: float = _f(0.0, "joint 2 Coulomb friction torque [N m] (smoothed by tanh)", NONNEG)
    gravity: float = _f(
        0.0, "gravity along -y [m/s^2]; 0 = horizontal plane, as in the thesis", NONNEG
    )

    @property
    def reach(self) -> float:
        """Largest distance of the tool tip from the base [m]."""
        return self.l1 + self.l2


@dataclass(**_FROZEN)
class WallParams(_Section):
    """The two-stage wall, normal along +x (``docs/model.md``, section "The wall")."""

    x1: float = _f(0.60, "stage 1 face position [m]")
    gap_half: float = _f(0.10, "half width of the opening in stage 1, |y| < gap_half [m]", POS)
    x2: float = _f(0.65, "stage 2 (recess floor) face position [m]; must exceed x1")
    stiffness: float = _f(1.0e4, "contact spring constant k [N/m]", POS)
    damping: float = _f(30.0, "contact damper b, acting only while compressing [N s/m]", NONNEG)
    side_walls: bool = _f(False, "the recess's side faces |y| = gap_half push back in y")


@dataclass(**_FROZEN)
class ControlParams(_Section):
    """The action set: directions of a constant Cartesian tool force (``docs/model.md``,
    "The control")."""

    force: float = _f(10.0, "magnitude |F| of the commanded tool force [N]", POS)
    n_actions: int = _f(
        37, "number of force directions over [-pi, pi] (both ends at pi)", AT_LEAST_2
    )


@dataclass(**_FROZEN)
class SimParams(_Section):
    """Fixed-step rigid-body simulation (``docs/model.md``, "The simulation")."""

    dt: float = _f(1e-3, "integration substep [s]", POS)
    step_duration: float = _f(0.1, "one learning step holds one action this long [s]", POS)
    integrator: str = _f(
        "semi_implicit_euler",
        "semi_implicit_euler (default) or rk4 (latch held over the substep)",
        choices=("semi_implicit_euler", "rk4"),
    )
    success_hold: float = _f(
        0.1, "pressing stage 2 longer than this, without interruption, is success [s]", POS
    )
    max_joint_speed: float = _f(
        200.0, "a joint faster than this means the integrator blew up [rad/s]", POS
    )

    @property
    def substeps_per_step(self) -> int:
        return round(self.step_duration / self.dt)

    @property
    def hold_substeps(self) -> int:
        return round(self.success_hold / self.dt)


@dataclass(**_FROZEN)
class LearningParams(_Section):
    """Tabular Q-learning (``docs/model.md``, "Q-learning"), or a Stable-Baselines3 agent on
    the same task."""

    algorithm: str = _f(
        "q_learning",
        "the learner: q_learning (the thesis's table) or a Stable-Baselines3 algorithm on the "
        "Gymnasium environment (dqn, ppo, a2c; pip install -e '.[sb3]'), whose "
        "hyperparameters come from the sb3 section",
        choices=("q_learning", "dqn", "ppo", "a2c"),
    )
    observation: str = _f(
        "discrete",
        "what an SB3 agent observes: discrete (the table's state index, one-hot) or "
        "continuous (joint angles and speeds as floats)",
        choices=("discrete", "continuous"),
    )

    state: str = _f(
        "joint_angles",
        "what the position part of the state bins: joint_angles (thesis: q1, q2 over a full "
        "turn) or tool_position (tool x, y = fk(q) on a square grid of tool_bin_width, whose "
        "origin is shifted at random per seed so no grid line knows where the wall is)",
        choices=("joint_angles", "tool_position"),
    )
    n_bins: int = _f(25, "bins per joint angle over a full turn (state joint_angles)", AT_LEAST_2)
    tool_bin_width: float = _f(
        0.10, "side of a tool-position bin (state tool_position) [m]", POS
    )
    velocity_bins: int = _f(
        0, "bins per joint velocity; 0 = angles only (thesis), else a 4-D table", NONNEG
    )
    velocity_limit: float = _f(
        1.0, "joint velocities are binned over [-limit, limit], clamped [rad/s]", POS
    )
    alpha: float = _f(0.1, "learning rate alpha, in (0, 1]", UNIT_OPEN_CLOSED)
    learning_rate: str = _f(
        "constant",
        "constant (alpha), count (max(alpha, 1/n(s, a))) or mean (1/n(s, a): the sample "
        "average of the targets)",
        choices=("constant", "count", "mean"),
    )
    gamma: float = _f(0.9, "discount factor gamma, in [0, 1)", UNIT_CLOSED_OPEN)
    epsilon: float = _f(0.9, "exploration probability at episode 0, in [0, 1]", UNIT_CLOSED)
    epsilon_decay: float = _f(
        0.0, "linear decrease of epsilon per episode; 0 keeps it fixed (thesis)", NONNEG
    )
    epsilon_min: float = _f(0.0, "floor of the decaying epsilon, in [0, 1]", UNIT_CLOSED)
    success_bonus: float = _f(
        0.0, "added to the reward of a step that reaches success [m]; the step's max x alone "
        "pays as much for pressing the corner of recess floor and side wall", NONNEG
    )
    replay_sweeps: int = _f(
        0, "after every episode, this many sweeps over all stored transitions set each "
        "visited Q(s, a) to the mean of its targets r + gamma max Q(s', .) (Dyna-Q with the "
        "samples as the model); 0 = off (thesis)", NONNEG
    )
    terminal: str = _f(
        "skip",
        "success transition: skip (listing: never updated), terminal (target r), "
        "absorb (target r / (1 - gamma)), continue (no early end)",
        choices=("skip", "terminal", "absorb", "continue"),
    )

    def epsilon_at(self, episode: int) -> float:
        """Exploration probability of the 0-based ``episode``."""
        if self.epsilon_decay == 0.0:
            return self.epsilon
        return max(self.epsilon_min, self.epsilon - self.epsilon_decay * episode)


@dataclass(**_FROZEN)
class EpisodeParams(_Section):
    """Training episodes."""

    count: int = _f(1000, "number of training episodes", AT_LEAST_1)
    steps: int = _f(30, "learning steps per episode", AT_LEAST_1)
    start_x_min: float = _f(0.1, "random starts have tool x in [start_x_min, wall.x1) [m]")
    filter_lambda: float = _f(0.01, "exponential filter of the learning curve", UNIT_OPEN_CLOSED)
    filter_lambda_heavy: float = _f(
        0.001, "heavier exponential filter of the learning curve", UNIT_OPEN_CLOSED
    )


@dataclass(**_FROZEN)
class EvaluationParams(_Section):
    """Test simulations with the learned guide table (``docs/model.md``, "Evaluation protocol")."""

    duration: float = _f(6.0, "horizon of one test simulation [s]", POS)
    starts: int = _f(200, "random starts per evaluation", AT_LEAST_1)
    seed: int = _f(20250401, "seed of the evaluation starts (the same for every policy)")
    lookup: str = _f(
        "step",
        "the guide action is looked up once per step duration (step) or every substep",
        choices=("step", "substep"),
    )
    hold_kp: float = _f(1.0, "force hand-over: proportional gain on the contact-force error [-]",
                        NONNEG)
    hold_ki: float = _f(10.0, "force hand-over: integral gain on the contact-force error [1/s]",
                        NONNEG)
    hold_damping: float = _f(
        900.0, "force hand-over: damping of the tool speed along the wall normal [N s/m] "
        "(about critical for the ~50 kg effective mass of the Table 3.1 arm at the recess)",
        NONNEG)
    hold_tangential_damping: float = _f(
        100.0, "force hand-over: damping of the tool speed along the wall [N s/m]", NONNEG)
    hold_force_limit: float = _f(
        30.0, "force hand-over: largest commanded normal force [N]", POS)
    settle_band: float = _f(
        0.02, "force hand-over: settled once |F - F_ref| stays within this fraction of F_ref",
        UNIT_OPEN_CLOSED)
    eval_every: int = _f(
        0, "greedy evaluation during training every this many episodes, written to "
        "evaluations.csv; 0 = auto (10 evaluations per run; for the table fewer, as many as "
        "cost <= 10 % of its training loop), -1 = off",
        (lambda v: v >= -1, "must be >= 1, 0 (auto) or -1 (off)"))
    eval_starts: int = _f(
        20, "starts of the evaluation during training: the first ones of the evaluation "
        "starts (evaluation.seed)", AT_LEAST_1)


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


def _fac(default: float, doc: str, check: Check | None = None) -> Any:
    note = "; a value or a range [min, max] sampled per training episode"
    cut = doc.rindex(" [") if doc.endswith("]") else len(doc)
    return _f(Factor((float(default), float(default))), doc[:cut] + note + doc[cut:], check)


FRACTION: Check = (lambda v: -1 < v < 1, "must be in (-1, 1)")


@dataclass(**_FROZEN)
class PerturbationParams:
    """Sim-to-real factors, all off by default (docs/perturbations.md).

    A range is sampled per training episode from the run's generator (domain
    randomisation); ``forcerl evaluate`` uses fixed values only (a range evaluates at its
    nominal value: scale 1, offset 0, noise 0; ``forcerl robustness`` sweeps levels).
    """

    angle_noise: Factor = _fac(
        0.0, "sensing: std of Gaussian noise on the measured joint angles (what the state bins "
        "see; the true state is untouched) [rad]", NONNEG)
    velocity_noise: Factor = _fac(
        0.0, "sensing: std of Gaussian noise on the measured joint velocities [rad/s]", NONNEG)
    angle_quantum: Factor = _fac(
        0.0, "sensing: quantisation step of the measured joint angles; 0 = none [rad]", NONNEG)
    velocity_quantum: Factor = _fac(
        0.0, "sensing: quantisation step of the measured joint velocities [rad/s]", NONNEG)
    force_noise: Factor = _fac(
        0.0, "sensing: std of Gaussian noise on the measured contact force (what a continuous "
        "observation sees) [N]", NONNEG)
    force_quantum: Factor = _fac(
        0.0, "sensing: quantisation step of the measured contact force [N]", NONNEG)
    force_error: Factor = _fac(
        0.0, "actuation: relative error of the applied force magnitude, |F| (1 + e) [-]",
        FRACTION)
    force_angle_error: Factor = _fac(
        0.0, "actuation: error of the applied force direction, added to theta [deg]")
    delay: Factor = _fac(
        0.0, "actuation: command delay inside the substep loop, a multiple of simulation.dt "
        "and at most one step; the arm keeps the previous command until the new one "
        "arrives [ms]", NONNEG)
    viscous_scale: Factor = _fac(
        1.0, "arm: factor on the viscous friction B1, B2 (a range is drawn per joint) [-]",
        POS)
    coulomb_scale: Factor = _fac(
        1.0, "arm: factor on the Coulomb friction Fc1, Fc2 (a range is drawn per joint) [-]",
        POS)
    payload_mass_scale: Factor = _fac(1.0, "arm: factor on the link 2 mass m2 [-]", POS)
    payload_inertia_scale: Factor = _fac(1.0, "arm: factor on the link 2 inertia I2 [-]", POS)
    wall_x_offset: Factor = _fac(
        0.0, "wall: shift of the whole wall along x (x1 and x2) [m]")
    wall_tilt: Factor = _fac(
        0.0, "wall: rotation of the wall normal about z, about the point (x1, 0); stage 1, "
        "stage 2, the opening and the side walls rotate with it [deg]")
    wall_opening_scale: Factor = _fac(1.0, "wall: factor on the opening half width gap_half "
                                      "[-]", POS)
    wall_stiffness_scale: Factor = _fac(1.0, "wall: factor on the contact stiffness k [-]",
                                        POS)
    wall_damping_scale: Factor = _fac(1.0, "wall: factor on the contact damper b [-]", NONNEG)
    wall_keep_damping_ratio: bool = _f(
        False, "wall: the damper follows the stiffness as b sqrt(k' / k), so a stiffer wall "
        "keeps the nominal damping ratio (the same bounce); wall_damping_scale applies on top")
    wall_friction: Factor = _fac(
        0.0, "wall: Coulomb friction coefficient mu on every wall face: a tangential force "
        "of at most mu times the normal force, opposing the sliding (never adds energy) [-]",
        NONNEG)

    @property
    def randomised(self) -> tuple[str, ...]:
        """Names of the factors given as ranges (sampled per training episode)."""
        return tuple(f.name for f in fields(self)
                     if isinstance(getattr(self, f.name), Factor) and getattr(self, f.name).ranged)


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


SECTIONS: dict[str, type] = {
    "arm": ArmParams,
    "wall": WallParams,
    "control": ControlParams,
    "simulation": SimParams,
    "learning": LearningParams,
    "episodes": EpisodeParams,
    "evaluation": EvaluationParams,
    "perturbation": PerturbationParams,
}
_SECTION_NAME = {cls: name for name, cls in SECTIONS.items()}
TOP_LEVEL = ("name", "seed")
TOP_LEVEL_DOC = {
    "name": "experiment name; runs go to runs/<name>/",
    "seed": "seed of the training random-number generator (numpy PCG64)",
}
SB3_SECTION = "sb3"  # hyperparameters of an SB3 learner, checked by ``sb3_params``
# Sections whose values decide what a Q-table entry means: a checkpoint trained under
# one fingerprint must not be continued under another.
FINGERPRINT_SECTIONS = ("arm", "wall", "control", "simulation")
FINGERPRINT_LEARNING_KEYS = ("state", "n_bins", "tool_bin_width", "velocity_bins",
                             "velocity_limit")


@dataclass(**_FROZEN)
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
        problems = []
        why = name_problem(self.name)
        if why:
            problems.append(f"name = {self.name!r}: {why}")
        if (isinstance(self.seed, bool) or not isinstance(self.seed, int)
                or not 0 <= self.seed < MAX_INT):
            problems.append(f"seed = {self.seed!r}: must be an integer in [0, 2^62)")
        for key, cls in SECTIONS.items():
            if not isinstance(getattr(self, key), cls):
                problems.append(f"{key} = {getattr(self, key)!r}: must be a {cls.__name__}")
        if not problems:
            problems = self.cross_field_problems()
        if problems:
            raise ConfigError(problems)

    # -- construction -------------------------------------------------------------------
    @classmethod
    def from_mapping(cls, raw: Mapping[str, Any], source: str = "<config>") -> ExperimentConfig:
        """Validate ``raw`` (a parsed YAML mapping) and build the frozen config."""
        problems: list[str] = []
        if not isinstance(raw, Mapping):
            raise ConfigError(f"{source}: the file must hold a mapping of sections, got {raw!r}")
        valid = list(TOP_LEVEL) + list(SECTIONS) + [SB3_SECTION]
        kwargs: dict[str, Any] = {}
        for key, value in raw.items():
            if key not in valid:
                problems.append(f"{source}: unknown key {key!r}{_suggest(key, valid)}")
            elif key == "name":
                why = name_problem(value)
                if why:
                    problems.append(f"{source}: name = {value!r}: {why}")
                else:
                    kwargs["name"] = value
            elif key == SB3_SECTION:
                if value is not None and not isinstance(value, Mapping):
                    problems.append(f"{source}: sb3 = {value!r}: must be a mapping of "
                                    "hyperparameters")
                else:
                    kwargs["sb3"] = dict(value or {})
            elif key == "seed":
                seed = _coerce(int, value)
                if seed is None or not 0 <= seed < MAX_INT:
                    problems.append(f"{source}: seed = {value!r}: must be an integer >= 0 "
                                    "and < 2^62")
                else:
                    kwargs["seed"] = seed
            else:
                section = _build_section(SECTIONS[key], key, value, source, problems)
                if section is not None:
                    kwargs[key] = section
        if problems:
            raise ConfigError(problems)
        if "sb3" in kwargs or "learning" in kwargs:
            from forcerl_cli import sb3_params

            algorithm = kwargs.get("learning", LearningParams()).algorithm
            kwargs["sb3"] = sb3_params.resolve(algorithm, kwargs.get("sb3", {}), source)
        try:
            return cls(**kwargs)
        except ConfigError as exc:  # the cross-field rules
            raise ConfigError([f"{source}: {p}" for p in exc.problems]) from None

    def cross_field_problems(self) -> list[str]:
        """Rules that tie several fields together."""
        arm, wall, sim, ep, lr = self.arm, self.wall, self.simulation, self.episodes, self.learning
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
        n = sim.step_duration / sim.dt
        if abs(n - round(n)) > 1e-9 * max(1.0, n) or round(n) < 1:
            out.append(
                f"simulation.dt = {sim.dt!r}: must divide simulation.step_duration = "
                f"{sim.step_duration!r} into a whole number of substeps"
            )
        if sim.success_hold < sim.dt:
            out.append(f"simulation.success_hold = {sim.success_hold!r}: must be >= "
                       f"simulation.dt = {sim.dt!r} [s]")
        if lr.velocity_bins == 1:
            out.append("learning.velocity_bins = 1: must be 0 (off) or >= 2")
        if lr.epsilon_decay > 0 and lr.epsilon_min > lr.epsilon:
            out.append(f"learning.epsilon_min = {lr.epsilon_min!r}: must be <= "
                       f"learning.epsilon = {lr.epsilon!r}")
        if self.evaluation.duration < sim.step_duration:
            out.append(f"evaluation.duration = {self.evaluation.duration!r}: must be >= "
                       f"simulation.step_duration = {sim.step_duration!r} [s]")
        out.extend(perturbation_problems(self))
        return out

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


# -- helpers ---------------------------------------------------------------------------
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


def _suggest(key: str, valid: Iterable[str], list_valid: bool = True) -> str:
    """'; did you mean X?' for the nearest valid name, else the valid names (or nothing).
    Never the key itself (that is valid elsewhere: the caller says where)."""
    valid = [v for v in valid if v != str(key)]
    close = difflib.get_close_matches(str(key), valid, n=1, cutoff=0.5)
    if close:
        return f"; did you mean {close[0]!r}?"
    return f"; valid keys: {', '.join(valid)}" if list_valid else ""


def _coerce(kind: type, value: Any) -> Any:
    """Value as ``kind`` or None.  Numbers written as strings ('1e4') are accepted."""
    if isinstance(value, bool):
        return value if kind is bool else None
    if kind is bool:
        return None
    if kind is int:
        if isinstance(value, int):
            return value
        if isinstance(value, float) and value.is_integer():
            return int(value)
        return None
    if kind is float:
        if isinstance(value, int | float):
            return float(value)
        if isinstance(value, str):
            try:
                return float(value)
            except ValueError:
                return None
        return None
    if kind is str:
        return value if isinstance(value, str) else None
    if kind is Factor:
        if isinstance(value, list | tuple) and len(value) == 2:
            lo, hi = _coerce(float, value[0]), _coerce(float, value[1])
        else:
            lo = hi = _coerce(float, value)
        if lo is None or hi is None or not (math.isfinite(lo) and math.isfinite(hi)):
            return None
        return Factor((lo, hi))
    raise TypeError(kind)


_TYPE_WORD = {float: "a number", int: "an integer", bool: "true or false", str: "a string",
              Factor: "a number or a range [min, max]"}


def _build_section(cls: type, name: str, raw: Any, source: str, problems: list[str]) -> Any:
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
            problems.append(f"{source}: unknown key {name}.{key}{_suggest(key, names)}")
            continue
        meta = cls.__dataclass_fields__[key].metadata
        kind = hints[key]
        v = _coerce(kind, value)
        if v is None or (kind is float and not math.isfinite(v)):
            problems.append(f"{source}: {name}.{key} = {value!r}: must be {_TYPE_WORD[kind]}")
            continue
        problem = _value_problem(name, key, value, v, meta)
        if problem:
            problems.append(f"{source}: {problem}")
            continue
        kwargs[key] = v
    if len(problems) > before:
        return None
    return cls(**kwargs)


def _value_problem(section: str, key: str, shown: Any, v: Any,
                   meta: Mapping[str, Any]) -> str | None:
    """The problem with value ``v`` (typed; ``shown`` as given) of ``section.key``, if any."""
    if isinstance(v, int) and not isinstance(v, bool) and abs(v) >= MAX_INT:
        return f"{section}.{key} = {shown!r}: must be below 2^62"
    choices = meta.get("choices")
    if choices and v not in choices:
        return (f"{section}.{key} = {shown!r}: must be one of {', '.join(choices)}"
                f"{_suggest(v, choices, list_valid=False)}")
    check = meta.get("check")
    if isinstance(v, Factor):
        if v.lo > v.hi:
            return f"{section}.{key} = {shown!r}: a range [min, max] needs min <= max"
        if check and not (check[0](v.lo) and check[0](v.hi)):
            return f"{section}.{key} = {shown!r}: {check[1]}{_unit(meta['doc'])}"
        return None
    if check and not check[0](v):
        return f"{section}.{key} = {shown!r}: {check[1]}{_unit(meta['doc'])}"
    return None


def _unit(doc: str) -> str:
    if "[" in doc and doc.endswith("]"):
        return " " + doc[doc.rindex("["):]
    return ""


# -- loading ---------------------------------------------------------------------------
def parse_overrides(overrides: Iterable[str]) -> list[tuple[list[str], Any, str]]:
    """``['learning.alpha=0.2', 'seed=3']`` -> [(path, value, text)]; values parsed as YAML."""
    out = []
    for text in overrides:
        if "=" not in text:
            raise ConfigError(f"override {text!r}: must be KEY=VALUE, e.g. learning.alpha=0.2")
        key, _, value = text.partition("=")
        try:
            parsed = safe_yaml.loads(value, f"override {text!r}") if value.strip() else None
        except safe_yaml.YamlRefusedError:
            raise
        except ConfigError:
            parsed = value
        out.append((key.strip().split("."), parsed, text))
    return out


def apply_overrides(raw: dict[str, Any], overrides: Iterable[str]) -> dict[str, Any]:
    """Return a copy of ``raw`` with dotted ``key=value`` overrides applied."""
    raw = json.loads(json.dumps(raw, default=str)) if raw else {}
    problems = []
    for path, value, text in parse_overrides(overrides):
        if len(path) == 1:
            if path[0] in SECTIONS:
                problems.append(f"override {text!r}: {path[0]} is a section; give "
                                f"{path[0]}.KEY=VALUE")
                continue
            if path[0] not in TOP_LEVEL:
                problems.append(f"override {text!r}: unknown key {path[0]!r}"
                                f"{_suggest(path[0], list(TOP_LEVEL) + list(SECTIONS))}")
                continue
            raw[path[0]] = value
        elif len(path) == 2 and path[0] == SB3_SECTION:
            sec = raw.setdefault(SB3_SECTION, {}) or {}
            raw[SB3_SECTION] = sec
            sec[path[1]] = value
        elif len(path) == 2:
            section, key = path
            if section not in SECTIONS:
                problems.append(f"override {text!r}: unknown section {section!r}"
                                f"{_suggest(section, [*SECTIONS, SB3_SECTION])}")
                continue
            names = [f.name for f in fields(SECTIONS[section])]
            if key not in names:
                problems.append(f"override {text!r}: unknown key {section}.{key}"
                                f"{_suggest(key, names)}")
                continue
            sec = raw.setdefault(section, {}) or {}
            raw[section] = sec
            sec[key] = value
        else:
            problems.append(f"override {text!r}: keys have the form section.key or a top-level "
                            "name")
    if problems:
        raise ConfigError(problems)
    return raw


def preset_names() -> list[str]:
    return sorted(p.stem for p in Path(str(resources.files("forcerl_cli") / "presets"))
                  .glob("*.yaml"))


def resolve_experiment(name: str | Path) -> Path:
    """A file path as given, or a built-in preset's path for a bare preset name."""
    path = Path(name)
    bare = path.suffix == "" and len(path.parts) == 1
    if bare and not path.exists() and path.name in preset_names():
        return preset_path(path.name)
    return path


def read_yaml(path: str | Path, holds: str = "a mapping of sections") -> dict[str, Any]:
    """Parse a YAML experiment file (or another mapping: ``holds`` says what it must hold);
    syntax errors name the file and line."""
    path = Path(path)
    try:
        with path.open("rb") as f:
            data = f.read(safe_yaml.MAX_BYTES + 1)
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such experiment file (built-in presets: "
                          f"{', '.join(preset_names())})") from None
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read: {exc.strerror}") from None
    raw = safe_yaml.loads(safe_yaml.decode(data, str(path)), str(path))
    if raw is None:
        return {}
    if not isinstance(raw, dict):
        raise ConfigError(f"{path}: the file must hold {holds}, got {raw!r}")
    return raw


DEFAULT_PRESET = "recommended"


def preset_path(name: str) -> Path:
    """Path of a preset shipped inside the package (``recommended``, ``thesis``, ...)."""
    return Path(str(resources.files("forcerl_cli") / "presets" / f"{name}.yaml"))


def load_experiment(
    path_or_mapping: str | Path | Mapping[str, Any] | None = None,
    overrides: Iterable[str] = (),
) -> ExperimentConfig:
    """Load, override and validate an experiment.

    Parameters
    ----------
    path_or_mapping : a YAML file, an already parsed mapping, or None for the built-in
        default (``recommended``).
    overrides : dotted ``key=value`` strings, e.g. ``("learning.alpha=0.2", "seed=3")``.
    """
    if path_or_mapping is None:
        path_or_mapping = preset_path(DEFAULT_PRESET)
    if isinstance(path_or_mapping, Mapping):
        raw, source = dict(path_or_mapping), "<mapping>"
    else:
        path_or_mapping = resolve_experiment(path_or_mapping)
        raw, source = read_yaml(path_or_mapping), str(path_or_mapping)
    overrides = list(overrides)
    raw = apply_overrides(raw, overrides)
    if "name" not in raw and not isinstance(path_or_mapping, Mapping):
        raw["name"] = Path(path_or_mapping).stem
    try:
        return ExperimentConfig.from_mapping(raw, source=source)
    except ConfigError as exc:
        raise ConfigError([_blame_override(p, source, overrides) for p in exc.problems]
                          ) from None


def _blame_override(problem: str, source: str, overrides: list[str]) -> str:
    """A problem with a key an override set names that override, not the file."""
    rest = problem.removeprefix(f"{source}: ")
    for text in reversed(overrides):
        key = text.partition("=")[0].strip()
        # the key's own problem, or a rule between keys that names it ("x2 must be > x1")
        if re.search(rf"(^|[\s(]){re.escape(key)}( = |[;\s]|$)", rest):
            return f"override {text!r}: {rest}"
    return problem


def explain() -> str:
    """Every key with its default and documentation, for ``forcerl validate --explain``."""
    lines = []
    for key in TOP_LEVEL:
        default = getattr(ExperimentConfig(), key)
        lines.append(f"{key}: {default!r}\n    {TOP_LEVEL_DOC[key]}")
    for section, cls in SECTIONS.items():
        lines.append(f"\n{section}:  # {cls.__doc__}")
        for f in fields(cls):
            choices = f.metadata.get("choices")
            extra = f" (one of: {', '.join(choices)})" if choices else ""
            default = f.default.as_yaml() if isinstance(f.default, Factor) else f.default
            lines.append(f"  {f.name}: {default!r}\n      {f.metadata['doc']}{extra}")
    lines.append("\nsb3:  # hyperparameters of an SB3 learner (learning.algorithm dqn, ppo or "
                 "a2c): keywords of its constructor; defaults tuned for this task in "
                 "forcerl_cli/sb3_params.py (DEFAULTS)")
    return "\n".join(lines)
