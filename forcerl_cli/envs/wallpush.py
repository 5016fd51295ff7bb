"""``WallPushEnv``: the learner's task as a Gymnasium environment (``forcerl/WallPush-v0``)."""

from __future__ import annotations

import math
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from forcerl_cli.config import ExperimentConfig, load_experiment
from forcerl_cli.errors import ConfigError, EvaluationError
from forcerl_cli.registration import DEFAULT_EXPERIMENT, DEFAULT_MAX_EPISODE_STEPS, ENV_ID
from forcerl_cli.sim import kernels
from forcerl_cli.sim.layouts import (
    EV_FX,
    EV_FY,
    EV_LATCH,
    EV_STATE,
    EV_STATUS,
    EV_SUCCESS,
    EV_VX,
    EV_VY,
    EV_X,
    EV_Y,
    N_EV,
    N_OBS,
    N_STATE,
    O_FX,
    O_LATCH,
    OBSERVATION,
    OK,
    S_Q1,
    S_Q2,
    StepEvents,
)
from forcerl_cli.sim.simulation import inside_wall

OBSERVATIONS = ("discrete", "continuous")
OBS_NAMES = OBSERVATION.names
"""names of the continuous observation's components, in order (``layouts.OBSERVATION``)"""


def resolve_config(cfg: ExperimentConfig | None, experiment: str | Path | None,
                   overrides: Sequence[str]) -> ExperimentConfig:
    """The env's config: ``cfg`` as given, else the experiment (preset name or YAML path;
    default ``DEFAULT_EXPERIMENT``) with the dotted ``key=value`` overrides applied.  Errors
    are the CLI's one-line ``ConfigError``s."""
    if isinstance(overrides, str):
        overrides = [overrides]
    if cfg is not None and experiment is not None:
        raise ConfigError("give the env a config (cfg) or an experiment, not both")
    if cfg is None:
        return load_experiment(DEFAULT_EXPERIMENT if experiment is None else experiment,
                               overrides)
    if not isinstance(cfg, ExperimentConfig):
        raise ConfigError(f"cfg must be an ExperimentConfig, got {type(cfg).__name__}")
    return load_experiment(cfg.to_mapping(), overrides) if overrides else cfg


def check_observation(observation: str) -> str:
    if observation not in OBSERVATIONS:
        raise ConfigError(f"observation {observation!r}: must be discrete or continuous")
    return observation


def start_pose(cfg: ExperimentConfig, q: Any) -> tuple[float, float]:
    """``options["q"]`` of ``reset`` checked: two finite angles outside the wall [rad]."""
    try:
        q1, q2 = (float(v) for v in np.asarray(q, dtype=np.float64).reshape(2))
    except (TypeError, ValueError):
        raise EvaluationError(f"reset option q = {q!r}: must be two joint angles (q1, q2) "
                              "in rad, e.g. (1, 1)") from None
    if not (math.isfinite(q1) and math.isfinite(q2)):
        raise EvaluationError(f"reset option q = {q!r}: the angles must be finite [rad]")
    reason = inside_wall(cfg, q1, q2)
    if reason is not None:
        raise EvaluationError(f"reset option q: {reason}")
    return q1, q2


def warn_if_limit_is_not_steps(cfg: ExperimentConfig, limit: int, stacklevel: int = 4
                               ) -> None:
    """A warning when the registered episode limit (``limit``) is not the experiment's
    ``episodes.steps``: the limit wins, as Gymnasium's ``TimeLimit`` does."""
    steps = cfg.episodes.steps
    if limit != steps:
        warnings.warn(f"{ENV_ID}: episodes end after max_episode_steps = {limit} (the "
                      "registered limit unless you passed one), not after episodes.steps = "
                      f"{steps} of experiment {cfg.name!r}; pass max_episode_steps={steps} "
                      "for the experiment's", UserWarning, stacklevel=stacklevel)


def observation_space(cfg: ExperimentConfig, observation: str) -> spaces.Space:
    """``Discrete(n_states)`` or the continuous ``Box`` with bounds no state can leave."""
    if observation == "discrete":
        return spaces.Discrete(cfg.n_states)
    a, w = cfg.arm, cfg.wall
    vmax = cfg.simulation.max_joint_speed  # faster is a blow-up, which ends the episode
    vtool = (a.l1 + 2.0 * a.l2) * vmax  # |J dq| <= l1 |dq1| + l2 |dq1 + dq2|
    depth = a.reach + abs(w.x1) + abs(w.x2) + w.gap_half  # no face is pressed deeper
    fmax = w.stiffness * depth + w.damping * vtool
    high = np.array([1, 1, 1, 1, vmax, vmax, a.reach, a.reach, vtool, vtool, fmax, fmax, 1],
                    dtype=np.float64)
    low = -high
    low[O_FX] = low[O_LATCH] = 0.0  # the wall never pulls; the latch is 0 or 1
    return spaces.Box(low.astype(np.float32), high.astype(np.float32), dtype=np.float32)


class WallPushEnv(gym.Env):
    """The 2-link elbow arm pushing into the two-stage wall, one learning step per ``step``.

    The task is the learner's, exactly: ``step`` runs the compiled ``kernels.env_step``, which
    simulates the same substeps as training (``kernels.learning_step``, tested equal bit for
    bit), and scores them with the learner's reward.  The model is described in
    ``docs/model.md``.

    Construction
    ------------
    ``WallPushEnv(cfg)`` with an ``ExperimentConfig``, or
    ``WallPushEnv(experiment="fast", overrides=["wall.x1=0.55"])`` with a preset name or a
    YAML path and the dotted ``key=value`` overrides of the CLI.  A bad experiment or
    override raises the CLI's one-line ``ConfigError``.  ``env.cfg`` is the resolved config.
    ``overrides=["simulation.engine=mujoco"]`` runs the same task on MuJoCo
    (``docs/engines.md``).
    Registered as ``forcerl/WallPush-v0``
    (``gymnasium.make("forcerl/WallPush-v0", experiment=...)``).

    The default experiment is ``fast-progress`` (``registration.DEFAULT_EXPERIMENT``):
    ``fast``'s task, the one learned in the fewest steps (tabular Q-learning reaches 97 %
    greedy success in 1,000 episodes of it, against 61 % on ``recommended`` and 1 % on
    ``thesis``: the README's results table), with the ``progress`` reward at gamma 0.99,
    which agents learn with their own default settings (Rewards, below).  Its steps cost
    the same as ``recommended``'s (0.5 s of 500 substeps of 1 ms); a ``thesis`` step is 5
    times cheaper, but its episodes are 5 times longer (30 x 0.1 s), so every preset
    simulates 3 s per episode.  Its 256
    states (tool position bins) are fewer than the 625 joint-angle bins of ``recommended``
    and ``thesis``.

    Action space
    ------------
    ``Discrete(control.n_actions)``: action a pushes the tool with the constant Cartesian
    force |F| = ``control.force`` [N] in the direction theta = (a - m) pi / m,
    m = (n_actions - 1) / 2 (a = m is +x, towards the wall), applied as tau = J^T F for
    ``simulation.step_duration`` seconds of ``simulation.dt`` substeps.

    Observation space
    -----------------
    ``observation="discrete"`` (default): the learner's state index, ``Discrete(n_states)``
    (the binned joint angles, or tool position, and optional velocity bins of
    ``learning.state``; the index into the Q-table rows).

    ``observation="continuous"``: a float32 ``Box`` of 13 components:

    =====  ===========  ========================================================  ======
    index  name         meaning                                                   unit
    =====  ===========  ========================================================  ======
    0, 1   cos, sin q1  joint 1 angle from +x                                     -
    2, 3   cos, sin q2  joint 2 angle relative to link 1                          -
    4, 5   dq1, dq2     joint velocities, within +-simulation.max_joint_speed     rad/s
    6, 7   x, y         tool position, base at the origin, wall normal +x         m
    8, 9   vx, vy       tool velocity J dq                                        m/s
    10     Fx           contact force the tool applies to the wall along x (>= 0) N
    11     Fy           the same along y (side walls only)                        N
    12     in_recess    the wall latch: 1 once the tool entered the recess        -
    =====  ===========  ========================================================  ======

    The force and latch are those the next substep starts with (the wall law of
    ``docs/model.md``).

    Rewards
    -------
    ``learning.reward`` of the experiment (``kernels.env_reward``; its reference is
    ``rl.task.step_reward``), gamma = ``learning.gamma``, c = 0.1 [m] per step:

    - ``furthest_x`` (the thesis's, the tabular learner's): the largest tool x over the
      step's substeps [m], plus ``learning.success_bonus`` on the step that reaches success;
    - ``sparse``: -c, plus ``learning.success_bonus`` at success;
    - ``progress`` (``fast-progress``, the default): ``sparse``'s plus the potential-based
      shaping gamma Phi(s') - Phi(s), Phi = minus the tool's distance to the centre of the
      recess floor [m] (in the wall's frame), Phi(s') = 0 after a terminal step.

    With ``sparse`` and ``progress`` a blow-up pays -c / (1 - gamma) - Phi(s), and success
    is worth more than never succeeding for every gamma; with ``furthest_x``, never
    succeeding earns about 0.6 m a step, which agents with gamma near 1 prefer to success
    (``docs/environment.md``, "The reward").  ``info["success"]`` reports success with all.

    Episode end
    -----------
    ``terminated`` when the step reaches success (pressing the recess floor longer than
    ``simulation.success_hold``), as the learner's episode ends, except with
    ``learning.terminal: continue``, where success does not end it; and when the integrator
    blows up (``info["blown_up"]``; reward 0 with ``furthest_x``: nothing of that state is
    physical).

    ``truncated`` after the episode limit.  Constructed directly, that is the constructor's
    ``max_episode_steps``, else the experiment's ``episodes.steps``.  Through
    ``gymnasium.make``, it is Gymnasium's ``TimeLimit`` wrapper that truncates, as for any
    registered env: after ``make``'s ``max_episode_steps``, else after the registered 6
    (``episodes.steps`` of the default experiment; ``env.spec.max_episode_steps``), and never
    with ``max_episode_steps=-1``.  So an experiment with other ``episodes.steps`` needs them
    passed, ``gymnasium.make(ENV_ID, experiment="thesis", max_episode_steps=30)``; without
    them, a warning says so at the first episode that the registered limit ends.
    ``gymnasium.make_vec`` keeps the same limit in every vectorization mode.

    Starts
    ------
    ``reset(seed=...)`` seeds ``self.np_random``, which draws the start with the learner's
    sampler (``kernels.sample_start``: at rest, tool x in [episodes.start_x_min, wall.x1)).
    ``reset(options={"q": (q1, q2)})`` starts at rest at that pose [rad]; a pose with the
    tool inside the wall is refused with the reason (an ``EvaluationError``).

    Info
    ----
    ``success`` (bool), tool ``x``, ``y`` [m], ``vx``, ``vy`` [m/s], contact force ``fx``,
    ``fy`` [N], ``in_recess`` (bool), ``blown_up`` (bool), ``state`` (the learner's state
    index, also with continuous observations).

    Rendering
    ---------
    ``render_mode="rgb_array"``: a 256 x 256 RGB image of the arm, both wall stages and the
    recess floor (red once the tool is in the recess).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, cfg: ExperimentConfig | None = None, *,
                 experiment: str | Path | None = None, overrides: Sequence[str] = (),
                 observation: str = "discrete", render_mode: str | None = None,
                 max_episode_steps: int | None = None):
        self.cfg = resolve_config(cfg, experiment, overrides)
        self.observation_mode = check_observation(observation)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ConfigError(f"render_mode {render_mode!r}: must be rgb_array or None")
        if max_episode_steps is not None and max_episode_steps < 1:
            raise ConfigError(f"max_episode_steps {max_episode_steps!r}: must be >= 1")
        self.render_mode = render_mode
        self.metadata = dict(self.metadata,
                             render_fps=max(1, round(1.0 / self.cfg.simulation.step_duration)))
        self.action_space = spaces.Discrete(self.cfg.control.n_actions)
        self.observation_space = observation_space(self.cfg, observation)
        self._max_steps = max_episode_steps
        self._p = kernels.pack(self.cfg)
        self._env_step = kernels.env_step
        if self.cfg.simulation.engine == "mujoco":  # the same step on MuJoCo (docs/engines.md)
            from forcerl_cli.sim.mujoco_engine import MujocoArm

            self._env_step = MujocoArm(self.cfg, params=self._p).env_step
        self._nsub = self.cfg.simulation.substeps_per_step
        self._n_actions = self.cfg.control.n_actions
        self._bonus = self.cfg.learning.success_bonus
        self._end_on_success = self.cfg.learning.terminal != "continue"
        self._continuous = observation == "continuous"
        self._st = np.zeros(N_STATE)
        self._ev = np.zeros(N_EV)
        self._obs = np.zeros(N_OBS)
        self._t = 0
        self._horizon: int | None = self.cfg.episodes.steps
        self._ended = True  # the last step terminated the episode (or there was none)
        self._warned = False

    # -- Gymnasium API ------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[Any, dict[str, Any]]:
        super().reset(seed=seed)
        if (self._t == DEFAULT_MAX_EPISODE_STEPS and not self._ended and self._horizon is None
                and not self._warned):  # most likely make's registered TimeLimit ended it
            self._warned = True
            warn_if_limit_is_not_steps(self.cfg, self._t, stacklevel=3)
        if options and options.get("q") is not None:
            q1, q2 = start_pose(self.cfg, options["q"])
            self._st[:] = 0.0  # at rest, outside the recess, no command yet
            self._st[S_Q1], self._st[S_Q2] = q1, q2
        else:
            kernels.sample_start(self._p, self.np_random, self._st)
        self._t = 0
        self._horizon = self.horizon
        kernels.env_observe(self._p, self._st, self._ev, self._obs)
        self._ev[EV_SUCCESS], self._ev[EV_STATUS] = 0.0, OK
        return self._observation(), self._info(self._ev.tolist())

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        a = int(action)
        if not 0 <= a < self._n_actions:
            raise ValueError(f"action {action!r}: must be an integer in [0, {self._n_actions})")
        x0, y0 = self._ev[EV_X], self._ev[EV_Y]  # the tool before the step
        self._env_step(self._p, self._st, a, self._nsub, False, self._ev, self._obs)
        self._t += 1
        reward = kernels.env_reward(self._p, x0, y0, self._ev, self._bonus,
                                    self._end_on_success)
        e = self._ev.tolist()
        success = e[EV_SUCCESS] != 0.0
        blown_up = e[EV_STATUS] != OK
        terminated = self._ended = blown_up or (success and self._end_on_success)
        obs = int(e[EV_STATE]) if not self._continuous else self._obs.astype(np.float32)
        truncated = self._horizon is not None and self._t >= self._horizon
        return obs, reward, terminated, truncated, self._info(e)

    def render(self) -> np.ndarray | None:
        if self.render_mode != "rgb_array":
            return None
        from forcerl_cli.envs.render import draw

        return draw(self.cfg, float(self._st[0]), float(self._st[1]), self._ev[EV_LATCH] != 0.0)

    # -- beyond Gymnasium ---------------------------------------------------------------------
    @property
    def horizon(self) -> int | None:
        """Steps until the env itself truncates: the constructor's ``max_episode_steps``;
        else, made by ``gymnasium.make`` (which sets ``spec``), the spec's, None there: the
        ``TimeLimit`` wrapper truncates; else ``episodes.steps``."""
        if self._max_steps is not None:
            return self._max_steps
        if self.spec is not None:
            return self.spec.max_episode_steps
        return self.cfg.episodes.steps

    @property
    def params(self) -> np.ndarray:
        """The packed kernel parameters (``kernels.pack`` of ``cfg``), as simulated.  Writing
        into it changes the physics from the next step (e.g. a perturbation per episode);
        ``cfg`` stays as it was."""
        return self._p

    @property
    def state(self) -> np.ndarray:
        """A copy of the simulation state (q1, q2 [rad], dq1, dq2 [rad/s], latch, hold
        counter [substeps])."""
        return self._st.copy()

    def advance(self, action: int, n_substeps: int, stop_at_success: bool = False
                ) -> StepEvents:
        """Hold ``action`` for ``n_substeps`` substeps, without rewards or episode bookkeeping.

        For the evaluation protocol, which runs to its own horizon past any termination.
        Returns the step's events by name (``layouts.StepEvents``; substep indices count
        from this call's first substep).
        """
        self._env_step(self._p, self._st, int(action), n_substeps, stop_at_success,
                       self._ev, self._obs)
        return StepEvents(*self._ev.tolist())

    def current_observation(self) -> Any:
        """The observation of the current state."""
        return self._observation()

    def _observation(self) -> Any:
        if self._continuous:
            return self._obs.astype(np.float32)
        return int(self._ev[EV_STATE])

    @staticmethod
    def _info(e: list[float]) -> dict[str, Any]:
        return {"success": e[EV_SUCCESS] != 0.0, "x": e[EV_X], "y": e[EV_Y], "vx": e[EV_VX],
                "vy": e[EV_VY], "fx": e[EV_FX], "fy": e[EV_FY], "in_recess": e[EV_LATCH] != 0.0,
                "blown_up": e[EV_STATUS] != OK, "state": int(e[EV_STATE])}
