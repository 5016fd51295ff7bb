"""The sections of an experiment file: one frozen dataclass each, every field documented with
its unit and allowed range (``docs/experiments.md``; ``forcerl validate --explain`` prints
them).  Each section validates itself on construction (``fields.Section``)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, fields
from importlib.util import find_spec
from typing import Any, ClassVar

from forcerl_cli.config.fields import SECTION_NAMES, Factor, Section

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

FROZEN = {"frozen": True, "slots": True, "kw_only": True}

REWARDS = ("furthest_x", "sparse", "progress")
"""``learning.reward``'s choices; ``REWARDS.index(reward)`` is its kernel code"""
REWARD_STEP_COST = 0.1
"""the cost of one learning step with ``learning.reward`` sparse or progress [m]"""


@dataclass(**FROZEN)
class ArmParams(Section):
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


@dataclass(**FROZEN)
class WallParams(Section):
    """The two-stage wall, normal along +x (``docs/model.md``, section "The wall")."""

    x1: float = _f(0.60, "stage 1 face position [m]")
    gap_half: float = _f(0.10, "half width of the opening in stage 1, |y| < gap_half [m]", POS)
    x2: float = _f(0.65, "stage 2 (recess floor) face position [m]; must exceed x1")
    stiffness: float = _f(1.0e4, "contact spring constant k [N/m]", POS)
    damping: float = _f(30.0, "contact damper b, acting only while compressing [N s/m]", NONNEG)
    side_walls: bool = _f(False, "the recess's side faces |y| = gap_half push back in y")


@dataclass(**FROZEN)
class ControlParams(Section):
    """The action set: directions of a constant Cartesian tool force (``docs/model.md``,
    "The control")."""

    force: float = _f(10.0, "magnitude |F| of the commanded tool force [N]", POS)
    n_actions: int = _f(
        37, "number of force directions over [-pi, pi] (both ends at pi)", AT_LEAST_2
    )


@dataclass(**FROZEN)
class SimParams(Section):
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
    engine: str = _f(
        "native",
        "the physics engine: native (forcerl's compiled kernels) or mujoco (the same task "
        "as a MuJoCo scene, docs/engines.md; needs the extra: pip install -e '.[mujoco]')",
        (lambda v: v != "mujoco" or find_spec("mujoco") is not None,
         "MuJoCo is not installed: pip install -e '.[mujoco]'"),
        choices=("native", "mujoco"),
    )

    @property
    def substeps_per_step(self) -> int:
        return round(self.step_duration / self.dt)

    @property
    def hold_substeps(self) -> int:
        return round(self.success_hold / self.dt)


class EpsilonSchedule:
    """epsilon-greedy exploration decaying linearly per episode to a floor, for a learning
    section with the fields epsilon, epsilon_decay and epsilon_min."""

    __slots__ = ()
    epsilon: float
    epsilon_decay: float
    epsilon_min: float

    def epsilon_at(self, episode: int) -> float:
        """Exploration probability of the 0-based ``episode``."""
        if self.epsilon_decay == 0.0:
            return self.epsilon
        return max(self.epsilon_min, self.epsilon - self.epsilon_decay * episode)


@dataclass(**FROZEN)
class LearningParams(EpsilonSchedule, Section):
    """Tabular Q-learning (``docs/model.md``, "Q-learning"), or a Stable-Baselines3 agent on
    the same task."""

    # read by the table alone (an SB3 learner ignores them), and by SB3 alone
    TABLE_ONLY: ClassVar[frozenset[str]] = frozenset({
        "alpha", "learning_rate", "epsilon", "epsilon_decay", "epsilon_min", "replay_sweeps",
        "greedy_min_visits", "greedy_confidence", "success_credit"})
    SB3_ONLY: ClassVar[frozenset[str]] = frozenset({"observation"})

    algorithm: str = _f(
        "q_learning",
        "the learner: q_learning (the thesis's table) or a Stable-Baselines3 algorithm on the "
        "Gymnasium environment (dqn, ppo, a2c; sac and td3 need the continuous actions of "
        "an experiment in space; pip install -e '.[sb3]'), whose hyperparameters come from "
        "the sb3 section",
        choices=("q_learning", "dqn", "ppo", "a2c", "sac", "td3"),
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
    greedy_min_visits: int = _f(
        0, "the greedy (guide) action of a state is the best of its actions updated at "
        "least this many times, or of all its actions when none is; 0 = the best of all "
        "(thesis); e.g. 2: an action tried once cannot win on a single lucky sample", NONNEG
    )
    greedy_confidence: float = _f(
        0.0, "the guide table (the greedy policy that is tested and saved) takes the action "
        "maximising Q(s, a) - c / sqrt(n(s, a)), n the updates of the pair (at least 1): of two "
        "actions about as good, the one sampled more often, so a near-tie is not won by a "
        "thinly sampled action; training's greedy action stays max Q, so the learned table is "
        "that of c = 0; 0 = max Q (thesis)", NONNEG
    )
    success_credit: str = _f(
        "step",
        "which step a success is learned as: step (thesis: the step in which the hold "
        "completes, whatever its action) or hold_start (a success step that begins with the "
        "tool already holding is not learned; the step before it, in which the hold began, "
        "becomes the success transition, its reward plus success_bonus, with terminal "
        "terminal or absorb)",
        choices=("step", "hold_start"),
    )
    terminal: str = _f(
        "skip",
        "success transition: skip (listing: never updated), terminal (target r), "
        "absorb (target r / (1 - gamma)), continue (no early end)",
        choices=("skip", "terminal", "absorb", "continue"),
    )
    reward: str = _f(
        "furthest_x",
        "the reward of a step: furthest_x (thesis: the largest tool x over the step [m], plus "
        "success_bonus at success); sparse (-REWARD_STEP_COST per step, success_bonus at "
        "success, -REWARD_STEP_COST / (1 - gamma) on a blow-up) or progress (sparse plus the "
        "potential-based shaping gamma Phi(s') - Phi(s), Phi = minus the tool's distance to "
        "the centre of the recess floor [m], Phi = 0 after a terminal step): with either, "
        "success is worth more than never succeeding for every gamma; the SB3 learners and "
        "the env only (the table learns furthest_x)",
        choices=REWARDS,
    )


@dataclass(**FROZEN)
class EpisodeParams(Section):
    """Training episodes."""

    count: int = _f(1000, "number of training episodes", AT_LEAST_1)
    steps: int = _f(30, "learning steps per episode", AT_LEAST_1)
    start_x_min: float = _f(0.1, "random starts have tool x in [start_x_min, wall.x1) [m]")
    filter_lambda: float = _f(0.01, "exponential filter of the learning curve", UNIT_OPEN_CLOSED)
    filter_lambda_heavy: float = _f(
        0.001, "heavier exponential filter of the learning curve", UNIT_OPEN_CLOSED
    )


@dataclass(**FROZEN)
class EvaluationParams(Section):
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


def _fac(default: float, doc: str, check: Check | None = None) -> Any:
    note = "; a value or a range [min, max] sampled per training episode"
    cut = doc.rindex(" [") if doc.endswith("]") else len(doc)
    return _f(Factor((float(default), float(default))), doc[:cut] + note + doc[cut:], check)


FRACTION: Check = (lambda v: -1 < v < 1, "must be in (-1, 1)")


@dataclass(**FROZEN)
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
SECTION_NAMES.update({cls: name for name, cls in SECTIONS.items()})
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


