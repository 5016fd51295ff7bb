"""The array layouts that travel between the kernels, learning, IO and the views.

Every float64 array that leaves a kernel has one field table here: the training step log
(``L_*``), the per-substep record (``R_*``), the replay transitions (``T_*``), the
kernel's per-episode output (``EO_*``), the env's events and observation (``EV_*``, ``O_*``),
the simulation state (``S_*``), the regulator gains (``G_*``), the summary tuple of
``kernels.rollout`` (``ROLLOUT``, by name as ``RolloutSummary``) and the episode rows of
``episodes.csv`` (``EPISODE_COLUMNS``).  From each table come

- the column indices, as module-level ``int`` constants (numba freezes module globals as
  compile-time constants, so ``kernels`` imports them and indexes with them),
- a numpy structured dtype (``Layout.dtype``; ``Layout.structured`` views a float array),
- the MCAP schema field list (``Layout.schema_fields``: name, wire kind, doc with unit),
- the CSV header and lines (``Layout.csv_header``, ``Layout.csv_line``),
- reading by name: ``Layout.rows(arr)["fx"]`` (a ``Rows``: the float64 column, no copy) or
  ``Layout.columns(arr)`` (every column typed, copied).

Outside ``sim/`` nothing spells a column number, and readers name columns.  Named codes
used inside the kernels (terminal rules, learning-rate schedules, rollout policies, status)
live here too.  The model and
the meaning of each quantity: ``docs/model.md``.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import Any, NamedTuple

import numpy as np


class Field(NamedTuple):
    """One column: its name, its kind (``f64``, ``u32``, ``i64``, ``bool``; the array itself
    is float64), its unit (``""`` if none) and what it holds."""

    name: str
    kind: str
    unit: str
    doc: str


_NP = {"f64": "<f8", "u32": "<u4", "i64": "<i8", "bool": "?"}


@dataclass(frozen=True)
class Layout:
    """A field table: the columns of one float64 array layout, in order."""

    name: str
    fields: tuple[Field, ...]

    @property
    def n(self) -> int:
        """Number of columns."""
        return len(self.fields)

    @cached_property
    def names(self) -> tuple[str, ...]:
        return tuple(f.name for f in self.fields)

    @cached_property
    def _indices(self) -> dict[str, int]:
        return {f.name: i for i, f in enumerate(self.fields)}

    def index(self, name: str) -> int:
        """Column index of ``name`` (ValueError if the layout has no such column)."""
        try:
            return self._indices[name]
        except KeyError:
            raise ValueError(f"{self.name}: no column {name!r}") from None

    def zeros(self, rows: int) -> np.ndarray:
        """A float64 array of ``rows`` rows in this layout."""
        return np.zeros((rows, self.n))

    @property
    def dtype(self) -> np.dtype:
        """Structured dtype with one typed field per column."""
        return np.dtype([(f.name, _NP[f.kind]) for f in self.fields])

    def structured(self, arr: np.ndarray) -> np.ndarray:
        """Rows of a float64 array in this layout as a typed structured array."""
        arr = np.asarray(arr, dtype=np.float64).reshape(-1, self.n)
        out = np.empty(len(arr), self.dtype)
        for i, f in enumerate(self.fields):
            out[f.name] = arr[:, i] != 0 if f.kind == "bool" else arr[:, i]
        return out

    def columns(self, arr: np.ndarray) -> dict[str, np.ndarray]:
        """Rows of a float64 array in this layout as typed columns by name."""
        s = self.structured(arr)
        return {f.name: s[f.name] for f in self.fields}

    def rows(self, arr: np.ndarray) -> Rows:
        """A float64 array in this layout, read by column name (no copy)."""
        return Rows(self, np.asarray(arr, dtype=np.float64).reshape(-1, self.n))

    def schema_fields(self, kinds: dict[str, str] | None = None) -> list[tuple[str, str, str]]:
        """MCAP (protobuf) schema fields: (name, wire kind, doc [unit]); ``i64`` columns go on
        the wire as ``u32`` unless ``kinds`` says otherwise."""
        kinds = kinds or {}
        out = []
        for f in self.fields:
            kind = kinds.get(f.name, "u32" if f.kind == "i64" else f.kind)
            out.append((f.name, kind, f"{f.doc} [{f.unit}]" if f.unit else f.doc))
        return out

    @property
    def csv_header(self) -> str:
        """The CSV header line (no newline): the field names, comma-separated."""
        return ",".join(self.names)

    def csv_line(self, values: tuple) -> str:
        """One CSV line (no newline) of a row in this layout: integers and flags as ints,
        floats with ``repr`` (they read back bit for bit)."""
        return ",".join(repr(float(v)) if f.kind == "f64" else str(int(v))
                        for f, v in zip(self.fields, values, strict=True))


@dataclass(frozen=True)
class Rows:
    """Rows of one layout: ``rows["fx"]`` is a float64 column (a view of ``array``, in the
    array's units; flags 0.0 or 1.0), ``rows.array`` the (n, layout.n) array the kernels
    fill and the writers take.  Any other index (a row, a slice, a mask) reads ``array``."""

    layout: Layout
    array: np.ndarray

    def __getitem__(self, key: str | Any) -> np.ndarray:
        if isinstance(key, str):
            return self.array[:, self.layout.index(key)]
        return self.array[key]

    def __len__(self) -> int:
        return len(self.array)

    def __array__(self, dtype: Any = None, copy: bool | None = None) -> np.ndarray:
        return self.array if dtype is None else self.array.astype(dtype)

    @property
    def shape(self) -> tuple[int, ...]:
        return self.array.shape

    def head(self, n: int) -> Rows:
        """The first ``n`` rows (a view)."""
        return Rows(self.layout, self.array[:n])

    def then(self, more: Rows | np.ndarray) -> Rows:
        """These rows followed by ``more`` (same layout), copied into one array."""
        return Rows(self.layout, np.concatenate([self.array, np.asarray(more)]))

    def columns(self) -> dict[str, np.ndarray]:
        """Every column typed (``Layout.columns``)."""
        return self.layout.columns(self.array)


def _consts(layout: Layout, prefix: str) -> dict[str, int]:
    return {f"{prefix}{f.name.upper()}": i for i, f in enumerate(layout.fields)}


# -- the training step log (``kernels.train_episodes``: one row per executed step) --------
STEP_LOG = Layout("step log", (
    Field("episode", "i64", "", "training episode, from 0"),
    Field("step", "i64", "", "learning step within the episode, from 0"),
    Field("state", "i64", "", "discrete state index at the step's start"),
    Field("action", "i64", "", "action index"),
    Field("reward", "f64", "m", "reward of the step: largest tool x over its substeps"),
    Field("q_value", "f64", "", "Q(state, action) after the update"),
    Field("success", "bool", "", "the step ended in success"),
    Field("x", "f64", "m", "tool x at the step's end"),
    Field("y", "f64", "m", "tool y at the step's end"),
    Field("q1", "f64", "rad", "joint 1 angle at the step's start"),
    Field("q2", "f64", "rad", "joint 2 angle at the step's start"),
    Field("dq1", "f64", "rad/s", "joint 1 speed at the step's start"),
    Field("dq2", "f64", "rad/s", "joint 2 speed at the step's start"),
))
(L_EPISODE, L_STEP, L_STATE, L_ACTION, L_REWARD, L_QVALUE, L_SUCCESS, L_X, L_Y, L_Q1, L_Q2,
 L_DQ1, L_DQ2) = range(STEP_LOG.n)
N_LOG = STEP_LOG.n

# -- the substep record (``kernels.rollout`` / ``regulate``: one row per 1 ms substep) ----
RECORD = Layout("substep record", (
    Field("t", "f64", "s", "time at the substep's start"),
    Field("q1", "f64", "rad", "joint 1 angle"),
    Field("q2", "f64", "rad", "joint 2 angle"),
    Field("dq1", "f64", "rad/s", "joint 1 speed"),
    Field("dq2", "f64", "rad/s", "joint 2 speed"),
    Field("x", "f64", "m", "tool x"),
    Field("y", "f64", "m", "tool y"),
    Field("vx", "f64", "m/s", "tool speed x"),
    Field("vy", "f64", "m/s", "tool speed y"),
    Field("fx", "f64", "N", "contact force the tool applies to the wall, x (wall normal, >= 0)"),
    Field("fy", "f64", "N", "contact force the tool applies to the wall, y (side walls)"),
    Field("fcx", "f64", "N", "commanded force x"),
    Field("fcy", "f64", "N", "commanded force y"),
    Field("action", "i64", "", "action index in force (-1 while the force regulator drives)"),
    Field("in_recess", "bool", "", "the tool is inside the recess (after the substep)"),
    Field("hold", "i64", "", "success counter: substeps pressed on the recess floor "
          "(after the substep)"),
))
(R_T, R_Q1, R_Q2, R_DQ1, R_DQ2, R_X, R_Y, R_VX, R_VY, R_FX, R_FY, R_FCX, R_FCY, R_ACTION,
 R_IN_RECESS, R_HOLD) = range(RECORD.n)
N_REC = RECORD.n

# -- the replay transitions (``kernels.train_episodes`` with replay sweeps) ----------------
TRANSITIONS = Layout("replay transitions", (
    Field("s", "i64", "", "state index"),
    Field("a", "i64", "", "action index"),
    Field("r", "f64", "m", "learning reward (reward plus the success bonus on success)"),
    Field("s2", "i64", "", "next state index"),
    Field("done", "bool", "", "the transition ended the episode"),
))
T_S, T_A, T_R, T_S2, T_DONE = range(TRANSITIONS.n)
N_TRANS = TRANSITIONS.n

# -- the kernel's per-episode output (``ep_out`` of ``kernels.train_episodes``) ------------
EPISODE_OUT = Layout("episode output", (
    Field("mean_reward", "f64", "m", "mean reward over the executed steps"),
    Field("steps", "i64", "", "learning steps executed"),
    Field("success", "bool", "", "the episode ended in success"),
    Field("epsilon", "f64", "", "exploration rate of the episode"),
))
EO_MEAN_REWARD, EO_STEPS, EO_SUCCESS, EO_EPSILON = range(EPISODE_OUT.n)
N_EP_OUT = EPISODE_OUT.n

# -- a training episode between two calls (``carry`` of ``kernels.train_steps``) -----------
EPISODE_CARRY = Layout("episode carry", (
    Field("state", "i64", "", "discrete state index the next step starts from"),
    Field("epsilon", "f64", "", "exploration rate of the episode"),
    Field("reward_sum", "f64", "m", "sum of the rewards of the steps so far"),
    Field("steps", "i64", "", "learning steps executed so far"),
    Field("succeeded", "bool", "", "a step so far ended in success"),
    Field("prev_state", "i64", "", "state of the last updated step (-1: none yet)"),
    Field("prev_action", "i64", "", "its action"),
    Field("prev_reward", "f64", "m", "its reward"),
    Field("prev_q", "f64", "", "its Q(s, a) before its update"),
))
(C_STATE, C_EPSILON, C_REWARD_SUM, C_STEPS, C_SUCCEEDED, C_PREV_STATE, C_PREV_ACTION,
 C_PREV_REWARD, C_PREV_Q) = range(EPISODE_CARRY.n)

# -- the episode rows (``episodes.csv``, ``TrainingChunk.episodes``, /train/episode) ------
EPISODES = Layout("episodes", (
    Field("episode", "i64", "", "training episode, from 1"),
    Field("mean_reward", "f64", "m", "mean reward over the executed steps"),
    Field("filtered", "f64", "m", "exponentially filtered mean reward (filter_lambda)"),
    Field("filtered_heavy", "f64", "m", "heavier filtered mean reward (filter_lambda_heavy)"),
    Field("epsilon", "f64", "", "exploration rate"),
    Field("steps", "i64", "", "learning steps executed"),
    Field("success", "bool", "", "the episode ended in success"),
))
EPISODE_COLUMNS = EPISODES.names

# -- the rollout summary (the tuple ``kernels.rollout`` returns) ---------------------------
ROLLOUT = Layout("rollout summary", (
    Field("status", "i64", "", "OK or BLOWN_UP"),
    Field("first_contact", "i64", "", "substep of the first wall contact, -1 = never"),
    Field("recess", "i64", "", "substep the tool entered the recess, -1 = never"),
    Field("success", "i64", "", "substep of success, -1 = never"),
    Field("peak_force", "f64", "N", "largest |F_ext| over the simulated substeps"),
    Field("final_force", "f64", "N", "|F_ext| at the last simulated substep"),
    Field("stage1", "bool", "", "the tool pressed stage 1"),
    Field("substeps", "i64", "", "substeps simulated"),
))


class RolloutSummary(NamedTuple):
    """``kernels.rollout``'s summary tuple by name (field order = ``ROLLOUT``)."""

    status: int
    first_contact: int
    recess: int
    success: int
    peak_force: float
    final_force: float
    stage1: int
    substeps: int


# -- one env step (``kernels.env_step``: the events buffer ``ev``) ---------------------------
ENV_EVENTS = Layout("env step events", (
    Field("reward", "f64", "m", "largest tool x over the step's substeps (-inf if none)"),
    Field("success", "bool", "", "the success test passed during the step"),
    Field("status", "i64", "", "OK or BLOWN_UP"),
    Field("nsim", "i64", "", "substeps simulated in the step"),
    Field("contact_k", "i64", "", "substep of the step's first wall contact, -1 = none"),
    Field("recess_k", "i64", "", "substep the latch was first on in the step, -1 = none"),
    Field("success_k", "i64", "", "substep of success in the step, -1 = none"),
    Field("f_success", "f64", "N", "normal contact force at the success substep"),
    Field("peak", "f64", "N", "largest |F_ext| in the step"),
    Field("last", "f64", "N", "|F_ext| at the step's last substep"),
    Field("stage1", "bool", "", "the tool pressed stage 1 in the step"),
    Field("x", "f64", "m", "tool x after the step"),
    Field("y", "f64", "m", "tool y after the step"),
    Field("vx", "f64", "m/s", "tool velocity x after the step"),
    Field("vy", "f64", "m/s", "tool velocity y after the step"),
    Field("fx", "f64", "N", "contact force x the next substep starts with (on the wall)"),
    Field("fy", "f64", "N", "contact force y the next substep starts with (on the wall)"),
    Field("latch", "bool", "", "the in-recess latch as the next substep sees it"),
    Field("state", "i64", "", "the learner's discrete state index after the step"),
))
(EV_REWARD, EV_SUCCESS, EV_STATUS, EV_NSIM, EV_CONTACT_K, EV_RECESS_K, EV_SUCCESS_K,
 EV_F_SUCCESS, EV_PEAK, EV_LAST, EV_STAGE1, EV_X, EV_Y, EV_VX, EV_VY, EV_FX, EV_FY, EV_LATCH,
 EV_STATE) = range(ENV_EVENTS.n)
N_EV = ENV_EVENTS.n



class StepEvents(NamedTuple):
    """One env step's events by name (field order = ``ENV_EVENTS``; every value a float, as
    in the buffer: flags 0.0 or 1.0, substeps -1.0 for none)."""

    reward: float
    success: float
    status: float
    nsim: float
    contact_k: float
    recess_k: float
    success_k: float
    f_success: float
    peak: float
    last: float
    stage1: float
    x: float
    y: float
    vx: float
    vy: float
    fx: float
    fy: float
    latch: float
    state: float


# -- the env's continuous observation (``kernels.env_observe``; float32 in the env) ---------
OBSERVATION = Layout("continuous observation", (
    Field("cos1", "f64", "", "cos q1"),
    Field("sin1", "f64", "", "sin q1"),
    Field("cos2", "f64", "", "cos q2"),
    Field("sin2", "f64", "", "sin q2"),
    Field("dq1", "f64", "rad/s", "joint 1 velocity"),
    Field("dq2", "f64", "rad/s", "joint 2 velocity"),
    Field("x", "f64", "m", "tool x"),
    Field("y", "f64", "m", "tool y"),
    Field("vx", "f64", "m/s", "tool velocity x"),
    Field("vy", "f64", "m/s", "tool velocity y"),
    Field("fx", "f64", "N", "contact force x on the wall"),
    Field("fy", "f64", "N", "contact force y on the wall"),
    Field("latch", "f64", "", "in-recess latch, 0 or 1"),
))
(O_COS1, O_SIN1, O_COS2, O_SIN2, O_DQ1, O_DQ2, O_X, O_Y, O_VX, O_VY, O_FX, O_FY,
 O_LATCH) = range(OBSERVATION.n)
N_OBS = OBSERVATION.n


# -- the simulation state ``st`` (kernels, in place) -----------------------------------------
STATE = Layout("simulation state", (
    Field("q1", "f64", "rad", "joint 1 angle"),
    Field("q2", "f64", "rad", "joint 2 angle"),
    Field("dq1", "f64", "rad/s", "joint 1 speed"),
    Field("dq2", "f64", "rad/s", "joint 2 speed"),
    Field("in_recess", "bool", "", "the in-recess latch"),
    Field("hold", "i64", "", "success counter: substeps pressed on the recess floor"),
    # the last commanded force, which a command delay still applies (docs/perturbations.md);
    # 0 at the start of an episode
    Field("cmd_x", "f64", "N", "last commanded force x"),
    Field("cmd_y", "f64", "N", "last commanded force y"),
))
S_Q1, S_Q2, S_DQ1, S_DQ2, S_IN_RECESS, S_HOLD, S_CMD_X, S_CMD_Y = range(STATE.n)
N_STATE = STATE.n

# -- the force regulator's gains (``kernels.regulate``: the ``gains`` array) -----------------
GAINS = Layout("regulator gains", (
    Field("kp", "f64", "", "proportional gain on the normal force error (evaluation.hold_kp)"),
    Field("ki", "f64", "1/s", "integral gain (evaluation.hold_ki)"),
    Field("damping", "f64", "N s/m", "normal damping (evaluation.hold_damping)"),
    Field("tangential_damping", "f64", "N s/m",
          "tangential damping (evaluation.hold_tangential_damping)"),
    Field("force_limit", "f64", "N", "largest commanded normal force "
          "(evaluation.hold_force_limit)"),
))
G_KP, G_KI, G_DAMPING, G_TANGENTIAL_DAMPING, G_FORCE_LIMIT = range(GAINS.n)

# -- the spatial arm (``sim.spatial``, ``sim.spatial_kernels``; docs/spatial.md) -------------
# One row per copy of the arm, beside its MuJoCo data: what the task keeps across substeps.
SPATIAL_CARRY = Layout("spatial carry", (
    Field("latch", "bool", "", "plate: the tool has passed the plate's top through the "
          "opening (cleared when it leaves above the top); surface: the last step's mean "
          "normal force was in band"),
    Field("hold", "i64", "", "plate: substeps in a row with the floor's force above "
          "force_threshold"),
    Field("slid", "f64", "m", "surface: distance slid along the plate over the steps in a row "
          "whose mean normal force was in band"),
    Field("floor_force", "f64", "N", "the floor's (surface: the plate's) normal force, last "
          "substep"),
    # the last commanded force, which a command delay still applies at a step's start
    Field("cmd_x", "f64", "N", "last commanded tool force x, world"),
    Field("cmd_y", "f64", "N", "last commanded tool force y, world"),
    Field("cmd_z", "f64", "N", "last commanded tool force z, world"),
    Field("applied_x", "f64", "N", "tool force applied in the last substep x, world"),
    Field("applied_y", "f64", "N", "tool force applied in the last substep y, world"),
    Field("applied_z", "f64", "N", "tool force applied in the last substep z, world"),
    Field("vx", "f64", "m/s", "tool velocity x at the step's end, world"),
    Field("vy", "f64", "m/s", "tool velocity y at the step's end, world"),
    Field("vz", "f64", "m/s", "tool velocity z at the step's end, world"),
))
(SC_LATCH, SC_HOLD, SC_SLID, SC_FLOOR_FORCE, SC_CMD_X, SC_CMD_Y, SC_CMD_Z, SC_APPLIED_X,
 SC_APPLIED_Y, SC_APPLIED_Z, SC_VX, SC_VY, SC_VZ) = range(SPATIAL_CARRY.n)
N_SPATIAL_CARRY = SPATIAL_CARRY.n

SPATIAL_TAIL = (
    Field("tool_x", "f64", "m", "tool position x, world"),
    Field("tool_y", "f64", "m", "tool position y, world"),
    Field("tool_z", "f64", "m", "tool position z, world"),
    Field("tool_vx", "f64", "m/s", "tool velocity x, world"),
    Field("tool_vy", "f64", "m/s", "tool velocity y, world"),
    Field("tool_vz", "f64", "m/s", "tool velocity z, world"),
    Field("ft_fx", "f64", "N", "wrist force x on the tool body, sensor frame"),
    Field("ft_fy", "f64", "N", "wrist force y on the tool body, sensor frame"),
    Field("ft_fz", "f64", "N", "wrist force z on the tool body, sensor frame"),
    Field("ft_tx", "f64", "N m", "wrist torque x on the tool body, sensor frame"),
    Field("ft_ty", "f64", "N m", "wrist torque y on the tool body, sensor frame"),
    Field("ft_tz", "f64", "N m", "wrist torque z on the tool body, sensor frame"),
    Field("latch", "f64", "", "the latch, 0 or 1"),
)
"""the observation's columns after the joints' (``spatial_obs``)"""


def spatial_obs(joints: tuple[str, ...]) -> Layout:
    """The spatial arm's observation for the arm joints ``joints``: q (one per joint), dq,
    then ``SPATIAL_TAIL`` (tool position and velocity, wrist F/T, latch)."""
    head = tuple(Field(f"q_{j}", "f64", "rad", f"angle of joint {j}") for j in joints)
    head += tuple(Field(f"dq_{j}", "f64", "rad/s", f"speed of joint {j}") for j in joints)
    return Layout("spatial observation", head + SPATIAL_TAIL)


SPATIAL_OBS = spatial_obs(tuple(f"joint{i}" for i in range(1, 8)))
"""the observation of the built-in Panda (7 joints); another arm's: ``spatial_obs``"""
SPO_TOOL, SPO_TOOL_V, SPO_FT, SPO_LATCH = 0, 3, 6, 12
"""offsets of the tail's groups after the 2 n_joints joint columns"""

# -- named codes of the kernels --------------------------------------------------------------
OK, BLOWN_UP = 0, 1
"""status of a kernel: fine, or the integrator diverged"""

TERMINAL_SKIP, TERMINAL_TERMINAL, TERMINAL_ABSORB, TERMINAL_CONTINUE = range(4)
TERMINAL_CODES = {"skip": TERMINAL_SKIP, "terminal": TERMINAL_TERMINAL,
                  "absorb": TERMINAL_ABSORB, "continue": TERMINAL_CONTINUE}
"""``learning.terminal`` -> code"""

LR_CONSTANT, LR_COUNT, LR_MEAN = range(3)
LR_CODES = {"constant": LR_CONSTANT, "count": LR_COUNT, "mean": LR_MEAN}
"""``learning.learning_rate`` -> code"""

POLICY_GUIDE, POLICY_RANDOM, POLICY_CONSTANT, POLICY_SEQUENCE = range(4)
"""policies of ``kernels.rollout``: guide table, uniform random, one action, given actions"""
POLICY_CODES = {"greedy": POLICY_GUIDE, "random": POLICY_RANDOM, "constant": POLICY_CONSTANT,
                "sequence": POLICY_SEQUENCE}


def _check() -> None:
    for layout, prefix in ((STEP_LOG, "L_"), (RECORD, "R_"), (TRANSITIONS, "T_"),
                           (EPISODE_OUT, "EO_"), (EPISODE_CARRY, "C_"), (ENV_EVENTS, "EV_"),
                           (OBSERVATION, "O_"), (SPATIAL_CARRY, "SC_"),
                           (STATE, "S_"), (GAINS, "G_")):
        for name, i in _consts(layout, prefix).items():
            got = globals().get(name.replace("Q_VALUE", "QVALUE"))
            if got != i:
                raise RuntimeError(f"layouts: {name} = {got}, its field table says {i}")
    for named, layout in ((RolloutSummary, ROLLOUT), (StepEvents, ENV_EVENTS)):
        if named._fields != layout.names:
            raise RuntimeError(f"layouts: {named.__name__} does not follow {layout.name}")


_check()
