"""The spatial experiment, ``SpatialConfig``: a robot arm from its MJCF in 3-D space, on the
thesis task carried over to a plate with an opening (``docs/spatial.md``).

An experiment file with a top-level ``scene`` section is spatial; its sections are the
dataclasses below, each field documented with its unit and range and validated on
construction, as the planar ``ExperimentConfig``'s are.  ``SpatialConfig.from_mapping`` is
its constructor from raw data: every problem (unknown keys with the nearest valid key, wrong
types, ranges, cross-field rules) in one ``ConfigError``, one line each.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from typing import Any, ClassVar

import yaml

from forcerl_cli.config.experiment import config_from_mapping, config_problems
from forcerl_cli.config.fields import SECTION_NAMES, Factor, Section
from forcerl_cli.config.sections import (
    AT_LEAST_1,
    FROZEN,
    NONNEG,
    POS,
    SB3_SECTION,
    UNIT_CLOSED,
    UNIT_CLOSED_OPEN,
    UNIT_OPEN_CLOSED,
    EpsilonSchedule,
    _f,
    _fac,
)
from forcerl_cli.errors import ConfigError

BUILTIN_MODELS = ("panda",)
"""robots shipped in the package (``builtin:NAME``): ``sim/assets/NAME.xml``"""
TASKS = ("plate", "surface")
ALGORITHMS = ("q_learning", "dqn", "ppo", "a2c", "sac", "td3")
SPATIAL_REWARDS = ("depth", "progress")
MIN_DIRECTIONS = 6
ANGLE: Any = (lambda v: -60.0 <= v <= 60.0, "must be in [-60, 60]")


def _model_ok(v: str) -> bool:
    kind, sep, rest = v.partition(":")
    if sep and kind == "builtin":
        return rest in BUILTIN_MODELS
    if sep and kind == "menagerie":
        return bool(rest) and "/" not in rest and ".." not in rest
    return v.endswith(".xml")


MODEL: Any = (_model_ok, "must be builtin:panda, menagerie:NAME (a MuJoCo Menagerie robot) "
              "or the path of an MJCF file ending in .xml")
NONEMPTY: Any = (lambda v: bool(v.strip()), "must not be empty")


@dataclass(**FROZEN)
class SceneParams(Section):
    """The robot (an MJCF and its tool site) and the task's scene: a plate of unknown pose
    with an opening onto a recess floor (task plate), or a flat surface (task surface)."""

    model: str = _f("builtin:panda", "the robot: builtin:panda (the package's Franka Emika "
                    "Panda), menagerie:NAME (MuJoCo Menagerie, pip install mujoco-menagerie) "
                    "or an MJCF file (a relative path is taken from the experiment file's "
                    "folder)", MODEL)
    tool_site: str = _f("tool", "the MJCF site that is the tool's tip; the chain of joints "
                        "from the world to its body is the arm", NONEMPTY)
    task: str = _f("plate", "plate (find the plate, its opening, press the recess floor) or "
                   "surface (hold a normal force while sliding)", choices=TASKS)
    plate_x: float = _f(0.55, "x of the plate's top-face centre, world frame [m]")
    plate_y: float = _f(0.0, "y of the plate's top-face centre, world frame [m]")
    plate_z: float = _f(0.25, "z of the plate's top-face centre, world frame [m]")
    plate_tilt_x: float = _f(0.0, "plate tilt about the world x axis [deg]", ANGLE)
    plate_tilt_y: float = _f(0.0, "plate tilt about the world y axis [deg]", ANGLE)
    plate_size: float = _f(0.40, "side of the square plate [m]", POS)
    plate_thickness: float = _f(0.02, "thickness of the plate [m]", POS)
    opening_u: float = _f(0.03, "opening centre along the plate's x axis, from its centre [m]")
    opening_v: float = _f(-0.02, "opening centre along the plate's y axis, from its centre [m]")
    clearance: float = _f(0.006, "opening half-width minus tool_radius: small = peg-in-hole "
                          "[m]", POS)
    recess_depth: float = _f(0.03, "depth of the recess floor below the plate's top face [m]",
                             POS)
    tool_radius: float = _f(0.012, "radius of the spherical tool tip [m]", POS)
    friction: float = _f(0.3, "sliding friction coefficient mu of tool on plate and floor [-]",
                         NONNEG)
    contact_stiffness: float = _f(3.0e4, "contact spring constant k (MuJoCo solref -k) [N/m]",
                                  POS)
    contact_damping: float = _f(350.0, "contact damper b (MuJoCo solref -b; about 2 sqrt(k), "
                                "critical: an underdamped tool chatters on the floor) [N s/m]",
                                NONNEG)
    start_x: float = _f(0.55, "centre x of the box of tool start positions, world [m]")
    start_y: float = _f(0.0, "centre y of the box of tool start positions, world [m]")
    start_z: float = _f(0.33, "centre z of the box of tool start positions, world [m]")
    start_half_x: float = _f(0.08, "half-size in x of the start box [m]", NONNEG)
    start_half_y: float = _f(0.08, "half-size in y of the start box [m]", NONNEG)
    start_half_z: float = _f(0.03, "half-size in z of the start box [m]", NONNEG)
    slide_distance: float = _f(0.10, "surface task: distance to slide with the force in band "
                               "[m]", POS)
    target_force: float = _f(10.0, "surface task: the normal force to hold [N]", POS)
    force_tolerance: float = _f(0.10, "surface task: the band, target_force x (1 +- this) [-]",
                                UNIT_OPEN_CLOSED)

    @property
    def opening_half(self) -> float:
        """Half-width of the square opening [m]."""
        return self.tool_radius + self.clearance


@dataclass(**FROZEN)
class ControllerParams(Section):
    """What makes the arm a torque-controlled robot under a Cartesian tool force:
    tau = J^T (F - D v) + N^T tau_posture, with gravity compensation and joint damping in the
    model (``docs/spatial.md``, "The controller")."""

    gravity_compensation: float = _f(1.0, "share of gravity compensated on the arm's bodies "
                                     "(MuJoCo gravcomp): 1 = full, 0 = none [-]", UNIT_CLOSED)
    joint_damping: float = _f(2.0, "viscous damping on every arm joint [N m s/rad]", NONNEG)
    posture_stiffness: float = _f(10.0, "null-space posture spring towards the posture "
                                  "[N m/rad]", NONNEG)
    posture_damping: float = _f(1.0, "null-space posture damper [N m s/rad]", NONNEG)
    posture: str = _f("home", "the posture the null-space term holds: the model's keyframe of "
                      "this name, else its qpos0", NONEMPTY)
    tool_damping: float = _f(60.0, "Cartesian damper on the tool's velocity, tau += -J^T D v: "
                             "a free tool moves along the force at about force / D [N s/m]",
                             NONNEG)


@dataclass(**FROZEN)
class SpatialControlParams(Section):
    """The action: a Cartesian tool force, from a set of directions or continuous."""

    actions: str = _f("discrete", "discrete (n_actions directions on the sphere, both poles "
                      "among them, of magnitude force) or continuous (a Box(3) force, its norm "
                      "clipped to force)", choices=("discrete", "continuous"))
    n_actions: int = _f(26, "number of force directions (discrete) [-]",
                        (lambda v: v >= MIN_DIRECTIONS, f"must be >= {MIN_DIRECTIONS}"))
    force: float = _f(10.0, "magnitude of the tool force, or the bound of its norm [N]", POS)


@dataclass(**FROZEN)
class SpatialSimParams(Section):
    """Time steps, the success test and the blow-up guard."""

    dt: float = _f(0.002, "MuJoCo's timestep, one substep [s]", POS)
    step_duration: float = _f(0.05, "one learning step holds one action this long [s]", POS)
    success_hold: float = _f(0.1, "plate task: the floor's force must stay above "
                             "force_threshold this long without interruption [s]", POS)
    force_threshold: float = _f(5.0, "plate task: the floor's normal force that counts as a "
                                "press [N]", POS)
    max_tool_speed: float = _f(3.0, "a tool faster than this ends the episode as blown up "
                               "[m/s]", POS)

    @property
    def substeps(self) -> int:
        return round(self.step_duration / self.dt)

    @property
    def hold_substeps(self) -> int:
        return round(self.success_hold / self.dt)


@dataclass(**FROZEN)
class SpatialLearningParams(EpsilonSchedule, Section):
    """The learner: a Q-table over 3-D tool-position bins, or an SB3 agent on the env."""

    # read by the table alone (an SB3 learner ignores them), and by SB3 alone
    TABLE_ONLY: ClassVar[frozenset[str]] = frozenset({
        "tool_bin_width", "slide_bins", "alpha", "learning_rate", "epsilon", "epsilon_decay",
        "epsilon_min"})
    SB3_ONLY: ClassVar[frozenset[str]] = frozenset()

    algorithm: str = _f("q_learning", "q_learning (a table over tool-position bins and the "
                        "latch) or a Stable-Baselines3 algorithm on the env (dqn, ppo, a2c, sac, "
                        "td3; pip install -e '.[sb3]'); sac and td3 need control.actions "
                        "continuous, q_learning and dqn discrete", choices=ALGORITHMS)
    tool_bin_width: float = _f(0.02, "side of a cubic tool-position bin of the table [m]", POS)
    slide_bins: int = _f(1, "surface task: the table's state also holds the distance slid so "
                         "far, in this many equal bins over [0, scene.slide_distance]; 1 = not "
                         "in the state (the plate task takes 1 only)", AT_LEAST_1)
    alpha: float = _f(0.1, "learning rate alpha, in (0, 1]", UNIT_OPEN_CLOSED)
    learning_rate: str = _f("mean", "constant (alpha), count (max(alpha, 1/n(s, a))) or mean "
                            "(1/n(s, a))", choices=("constant", "count", "mean"))
    gamma: float = _f(0.9, "discount factor gamma, in [0, 1)", UNIT_CLOSED_OPEN)
    epsilon: float = _f(0.9, "exploration probability at episode 0, in [0, 1]", UNIT_CLOSED)
    epsilon_decay: float = _f(0.0003, "linear decrease of epsilon per episode; 0 keeps it "
                              "fixed", NONNEG)
    epsilon_min: float = _f(0.05, "floor of the decaying epsilon, in [0, 1]", UNIT_CLOSED)
    success_bonus: float = _f(1.0, "added to the reward of the step that reaches success",
                              NONNEG)
    terminal: str = _f("absorb", "success transition: skip (never updated), terminal (target "
                       "r) or absorb (target r / (1 - gamma))",
                       choices=("skip", "terminal", "absorb"))
    reward: str = _f("depth", "depth (the thesis's furthest x in 3-D: the step's largest depth "
                     "of the tool below the plate's top [m], plus success_bonus at success) or "
                     "progress (a step cost plus potential-based shaping towards the goal; "
                     "docs/spatial.md)", choices=SPATIAL_REWARDS)


@dataclass(**FROZEN)
class SpatialEpisodeParams(Section):
    """The training budget."""

    count: int = _f(3000, "number of training episodes", AT_LEAST_1)
    steps: int = _f(60, "learning steps per episode", AT_LEAST_1)
    filter_lambda: float = _f(0.01, "exponential filter of the learning curve", UNIT_OPEN_CLOSED)
    filter_lambda_heavy: float = _f(0.001, "heavier filter of the learning curve",
                                    UNIT_OPEN_CLOSED)


@dataclass(**FROZEN)
class SpatialEvaluationParams(Section):
    """The test protocol: greedy episodes from starts drawn with their own seed."""

    duration: float = _f(3.0, "horizon of one test episode [s]", POS)
    starts: int = _f(100, "random starts per evaluation", AT_LEAST_1)
    seed: int = _f(20261221, "seed of the evaluation starts (the same for every policy)")
    eval_every: int = _f(0, "greedy evaluation during training every this many episodes, "
                         "written to evaluations.csv; 0 = auto (10 evaluations per run; for the "
                         "table fewer, as many as cost <= 10 % of its training loop), -1 = off",
                         (lambda v: v >= -1, "must be >= 1, 0 (auto) or -1 (off)"))
    eval_starts: int = _f(20, "starts per evaluation during training", AT_LEAST_1)


@dataclass(**FROZEN)
class SpatialPerturbationParams:
    """Sim-to-real factors of the spatial task, all off by default; a range is sampled per
    training episode (domain randomisation), ``forcerl robustness`` sweeps levels."""

    plate_offset: Factor = _fac(0.0, "pose: plate moved along its normal [m]")
    plate_shift_x: Factor = _fac(0.0, "pose: plate moved along world x [m]")
    plate_shift_y: Factor = _fac(0.0, "pose: plate moved along world y [m]")
    plate_tilt_x: Factor = _fac(0.0, "pose: extra plate tilt about world x [deg]")
    plate_tilt_y: Factor = _fac(0.0, "pose: extra plate tilt about world y [deg]")
    friction_scale: Factor = _fac(1.0, "contact: factor on the friction mu [-]", NONNEG)
    stiffness_scale: Factor = _fac(1.0, "contact: factor on the contact stiffness k [-]", POS)
    joint_noise: Factor = _fac(0.0, "sensing: std of noise on the observed joint angles [rad]",
                               NONNEG)
    velocity_noise: Factor = _fac(0.0, "sensing: std of noise on the observed joint speeds "
                                  "[rad/s]", NONNEG)
    ft_noise: Factor = _fac(0.0, "sensing: std of noise on the observed wrist forces [N]",
                            NONNEG)
    delay: Factor = _fac(0.0, "actuation: the commanded force starts this late in a step [s]",
                         NONNEG)

    def __post_init__(self) -> None:
        Section.__post_init__(self)  # type: ignore[arg-type]

    @property
    def randomised(self) -> tuple[str, ...]:
        """Names of the factors given as ranges (sampled per training episode)."""
        return tuple(f.name for f in fields(self) if getattr(self, f.name).ranged)


SPATIAL_SECTIONS: dict[str, type] = {
    "scene": SceneParams,
    "controller": ControllerParams,
    "control": SpatialControlParams,
    "simulation": SpatialSimParams,
    "learning": SpatialLearningParams,
    "episodes": SpatialEpisodeParams,
    "evaluation": SpatialEvaluationParams,
    "perturbation": SpatialPerturbationParams,
}
SECTION_NAMES.update({cls: name for name, cls in SPATIAL_SECTIONS.items()})
SPATIAL_FINGERPRINT_SECTIONS = ("scene", "controller", "control", "simulation")
"""sections whose values decide what a Q-table entry of a spatial run means"""
VALID_KEYS = ("name", "seed", *SPATIAL_SECTIONS, SB3_SECTION)


@dataclass(**FROZEN)
class SpatialConfig:
    """A spatial experiment: what ``forcerl train panda`` reads."""

    name: str = "panda"
    seed: int = 0
    scene: SceneParams = field(default_factory=SceneParams)
    controller: ControllerParams = field(default_factory=ControllerParams)
    control: SpatialControlParams = field(default_factory=SpatialControlParams)
    simulation: SpatialSimParams = field(default_factory=SpatialSimParams)
    learning: SpatialLearningParams = field(default_factory=SpatialLearningParams)
    episodes: SpatialEpisodeParams = field(default_factory=SpatialEpisodeParams)
    evaluation: SpatialEvaluationParams = field(default_factory=SpatialEvaluationParams)
    perturbation: SpatialPerturbationParams = field(default_factory=SpatialPerturbationParams)
    sb3: dict[str, Any] = field(default_factory=dict)
    """hyperparameters of an SB3 learner (constructor keywords), defaults filled in"""

    def __post_init__(self) -> None:
        problems = config_problems(self, SPATIAL_SECTIONS)
        if problems:
            raise ConfigError(problems)

    @classmethod
    def from_mapping(cls, raw: Mapping[str, Any], source: str = "<config>") -> SpatialConfig:
        """Validate ``raw`` (a parsed YAML mapping) and build the frozen config."""
        def sb3_for(kwargs: dict[str, Any]) -> dict[str, Any]:
            from forcerl_cli import sb3_params

            algorithm = kwargs.get("learning", SpatialLearningParams()).algorithm
            actions = kwargs.get("control", SpatialControlParams()).actions
            return sb3_params.resolve(algorithm, kwargs.get("sb3", {}), source, spatial=True,
                                      actions=actions)

        return config_from_mapping(cls, raw, source, SPATIAL_SECTIONS, sb3_for)

    def cross_field_problems(self) -> list[str]:
        """Rules that tie several fields together."""
        return spatial_problems(self)

    def to_mapping(self) -> dict[str, Any]:
        """Plain nested dict; ``from_mapping(to_mapping())`` round-trips."""
        m = dataclasses.asdict(self)
        m["perturbation"] = {k: v.as_yaml() for k, v in m["perturbation"].items()}
        return m

    def to_yaml(self) -> str:
        return yaml.safe_dump(self.to_mapping(), sort_keys=False)

    def fingerprint(self) -> str:
        """Hash of everything that decides what a Q-table entry means."""
        m = self.to_mapping()
        key = {s: m[s] for s in SPATIAL_FINGERPRINT_SECTIONS}
        key["learning"] = {"tool_bin_width": m["learning"]["tool_bin_width"]}
        if m["learning"]["slide_bins"] != 1:  # 1 keeps the fingerprints of earlier tables
            key["learning"]["slide_bins"] = m["learning"]["slide_bins"]
        blob = json.dumps(key, sort_keys=True).encode()
        return hashlib.sha256(blob).hexdigest()[:16]


def is_spatial(cfg: Any) -> bool:
    """``cfg`` is a spatial experiment (``SpatialConfig``), not the planar thesis task."""
    return isinstance(cfg, SpatialConfig)


def is_spatial_mapping(raw: Mapping[str, Any]) -> bool:
    """A parsed experiment file is spatial: it has a top-level ``scene`` section."""
    return isinstance(raw, Mapping) and "scene" in raw


def _multiple(value: float, of: float) -> bool:
    n = value / of
    return abs(n - round(n)) <= 1e-9 * max(1.0, n) and round(n) >= 1


def spatial_problems(cfg: SpatialConfig) -> list[str]:
    """Rules that tie several fields of a spatial experiment together (one line each)."""
    sc, ctl, sim, lr, ev, pt = (cfg.scene, cfg.control, cfg.simulation, cfg.learning,
                                cfg.evaluation, cfg.perturbation)
    out = []
    from forcerl_cli.sb3_params import action_problem

    alg = lr.algorithm
    why = action_problem(alg, ctl.actions, spatial=True)
    if why:
        out.append(why)
    for name in pt.randomised[:1] if alg != "q_learning" else ():  # the env's values are fixed
        out.append(f"perturbation.{name} = {getattr(pt, name).as_yaml()!r}: an SB3 agent on a "
                   "spatial experiment trains on fixed values (give one value; a range per "
                   "episode: the q_learning table)")
    if alg == "q_learning" and lr.reward != "depth":
        out.append(f"learning.reward = {lr.reward!r}: the table learns depth only; progress is "
                   "for the SB3 learners and the env")
    for key, value in (("step_duration", sim.step_duration), ("success_hold", sim.success_hold)):
        if not _multiple(value, sim.dt):
            out.append(f"simulation.{key} = {value!r}: must be a whole multiple (>= 1) of "
                       f"simulation.dt = {sim.dt!r} [s]")
    if ev.duration < sim.step_duration:
        out.append(f"evaluation.duration = {ev.duration!r}: must be >= simulation.step_duration "
                   f"= {sim.step_duration!r} [s]")
    if lr.epsilon_decay > 0 and lr.epsilon_min > lr.epsilon:
        out.append(f"learning.epsilon_min = {lr.epsilon_min!r}: must be <= learning.epsilon = "
                   f"{lr.epsilon!r}")
    if sc.task == "plate" and lr.slide_bins != 1:
        out.append(f"learning.slide_bins = {lr.slide_bins!r}: the plate task slides nothing; "
                   "allowed: 1 (more with scene.task: surface)")
    if sc.task == "plate":
        reach = max(abs(sc.opening_u), abs(sc.opening_v)) + sc.opening_half
        if reach >= sc.plate_size / 2:
            out.append(f"scene.opening_u/opening_v = ({sc.opening_u!r}, {sc.opening_v!r}): the "
                       f"opening (half-width {sc.opening_half:g} m) must lie inside the plate "
                       f"(half-size {sc.plate_size / 2:g} m)")
    for end in (pt.delay.lo, pt.delay.hi):
        if end > sim.step_duration + 1e-12:
            out.append(f"perturbation.delay = {pt.delay.as_yaml()!r}: must be <= "
                       f"simulation.step_duration = {sim.step_duration!r} [s]")
            break
        if end > 0 and not _multiple(end, sim.dt):
            out.append(f"perturbation.delay = {pt.delay.as_yaml()!r}: {end:g} s is not a "
                       f"multiple of simulation.dt = {sim.dt!r} [s]")
            break
    gamma = cfg.sb3.get("gamma", lr.gamma)
    if lr.reward == "progress" and gamma != lr.gamma:
        out.append(f"sb3.gamma = {gamma!r}: must be learning.gamma = {lr.gamma!r}, the discount "
                   f"of learning.reward = 'progress' (set both)")
    if not math.isfinite(sc.plate_z):
        out.append(f"scene.plate_z = {sc.plate_z!r}: must be finite")
    return out
