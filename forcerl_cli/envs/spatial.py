"""``SpatialEnv`` and ``SpatialVectorEnv``: the spatial task (a robot arm from its MJCF, a
plate with an opening, or a surface to slide on) as Gymnasium environments,
``forcerl/PandaPlate-v0`` and ``forcerl/PandaSurface-v0`` (``docs/spatial.md``, "The
environment").

Both step the compiled arm of ``sim.spatial`` (``SpatialArm``): the env one copy, the
vector env ``num_envs`` copies in one compiled call per step.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from forcerl_cli.config import SpatialConfig, is_spatial, load_experiment
from forcerl_cli.envs.vector import copy_seeds
from forcerl_cli.errors import ConfigError, EvaluationError
from forcerl_cli.registration import ENV_ID, PLATE_EXPERIMENT
from forcerl_cli.sim.layouts import OK
from forcerl_cli.sim.spatial import SpatialArm

LATCH = "latch"
"""the observation component that is the latch (0 or 1)"""
NOISE_TAG = 0x5E45
"""mixed into a reset seed for the copy's sensor-noise stream (``SpatialArm.seed_noise``), so
that it is not the stream of the starts"""


def resolve_spatial(cfg: SpatialConfig | str | Path | None,
                    overrides: Sequence[str] = ()) -> SpatialConfig:
    """The env's experiment: ``cfg`` as given, or the preset name or YAML path it is (None:
    ``PLATE_EXPERIMENT``), with the dotted ``key=value`` overrides applied.  A planar
    experiment, a bad one or a bad override is the CLI's one-line ``ConfigError``."""
    if isinstance(overrides, str):
        overrides = [overrides]
    if cfg is None:
        cfg = PLATE_EXPERIMENT
    if isinstance(cfg, SpatialConfig):
        out = load_experiment(cfg.to_mapping(), overrides) if overrides else cfg
    elif isinstance(cfg, str | Path):
        out = load_experiment(cfg, overrides)
    else:
        raise ConfigError(f"cfg = {type(cfg).__name__}: must be a SpatialConfig, a preset "
                          "name or the path of an experiment file")
    if not is_spatial(out):
        raise ConfigError(f"experiment {out.name!r} is planar (no scene section): the spatial "
                          f"env takes a spatial experiment such as panda; the planar task is "
                          f"{ENV_ID}")
    assert isinstance(out, SpatialConfig)
    ranged = out.perturbation.randomised
    if ranged:
        value = getattr(out.perturbation, ranged[0]).as_yaml()
        raise ConfigError(f"perturbation.{ranged[0]} = {value!r}: the env simulates fixed "
                          "values; a range is sampled per training episode by forcerl train "
                          "(give one value, or build an env per draw)")
    return out


def check_options(render_mode: str | None, max_episode_steps: int | None) -> None:
    """The constructor options both envs share, checked (one-line ``ConfigError``s)."""
    if render_mode is not None:
        raise ConfigError(f"render_mode {render_mode!r}: the spatial env renders nothing "
                          "itself; its 3-D view is Rerun (forcerl watch, docs/spatial.md)")
    if max_episode_steps is not None and max_episode_steps < 1:
        raise ConfigError(f"max_episode_steps {max_episode_steps!r}: must be >= 1")


def action_space(cfg: SpatialConfig) -> spaces.Space:
    """``Discrete(n_actions)`` or the continuous ``Box(-1, 1, (3,))``."""
    if cfg.control.actions == "discrete":
        return spaces.Discrete(cfg.control.n_actions)
    return spaces.Box(-1.0, 1.0, (3,), dtype=np.float32)


def observation_space(arm: SpatialArm) -> spaces.Box:
    """A float32 ``Box`` of ``arm.n_obs`` components: the whole float32 range (finite, so
    that Gymnasium's checker does not warn of infinite bounds) but for the latch, in [0, 1]."""
    high = np.full(arm.n_obs, np.finfo(np.float32).max, dtype=np.float32)
    low = -high
    if LATCH in arm.obs_names:
        i = list(arm.obs_names).index(LATCH)
        low[i], high[i] = 0.0, 1.0
    return spaces.Box(low, high, dtype=np.float32)


def forces(actions: Any, n: int, force: float) -> np.ndarray:
    """Continuous actions (n, 3) as tool forces [N]: each component clipped to [-1, 1], then
    the vector's norm to 1, times ``force``; a non-finite action is a ``ValueError``."""
    a = np.asarray(actions, dtype=np.float64)
    if a.size != 3 * n:
        raise ValueError(f"actions of shape {a.shape}: must be {n} forces of 3 components")
    a = np.clip(a.reshape(n, 3), -1.0, 1.0)
    if not np.isfinite(a).all():
        raise ValueError("actions: the forces must be finite")
    norm = np.sqrt((a * a).sum(axis=1, keepdims=True))
    return a / np.maximum(norm, 1.0) * force


def directions(actions: Any, n: int, n_actions: int) -> np.ndarray:
    """Discrete actions as (n,) int64 direction indices, each checked."""
    a = np.asarray(actions)
    if a.size != n or not (np.issubdtype(a.dtype, np.integer)
                           or np.array_equal(a, np.round(a))):
        raise ValueError(f"actions {actions!r}: must be {n} integers in [0, {n_actions})")
    a = a.astype(np.int64).reshape(n)
    bad = np.flatnonzero((a < 0) | (a >= n_actions))
    if bad.size:
        raise ValueError(f"action {a[bad[0]]}: must be an integer in [0, {n_actions})")
    return a


def start_option(value: Any) -> np.ndarray:
    """``options["start"]`` of ``reset``: a tool position (x, y, z), world frame [m]."""
    try:
        xyz = np.asarray(value, dtype=np.float64).reshape(3)
    except (TypeError, ValueError):
        raise EvaluationError(f"reset option start = {value!r}: must be a tool position "
                              "(x, y, z) in m, world frame") from None
    if not np.isfinite(xyz).all():
        raise EvaluationError(f"reset option start = {value!r}: must be finite [m]")
    return xyz


class SpatialEnv(gym.Env):
    """The spatial task, one learning step per ``step``: a robot arm from its MJCF, moved by
    a Cartesian tool force, on a plate with an opening (task ``plate``) or a surface
    (``surface``); the physics and the reward are the face's (``sim.spatial.SpatialArm``,
    ``docs/spatial.md``).

    Construction
    ------------
    ``SpatialEnv(cfg)`` with a ``SpatialConfig``, a preset name (``"panda"``) or the path of
    an experiment file; None is ``registration.PLATE_EXPERIMENT``.  ``overrides`` are the
    CLI's dotted ``key=value`` strings.  A bad experiment is the CLI's one-line
    ``ConfigError``; so is a perturbation given as a range (the env simulates the fixed
    values of ``perturbation``, which the face applies).
    Registered as ``forcerl/PandaPlate-v0`` and ``forcerl/PandaSurface-v0``
    (``gymnasium.make("forcerl/PandaPlate-v0", cfg=...)``).

    Action space
    ------------
    ``control.actions: discrete``: ``Discrete(control.n_actions)``, action a pushes the tool
    with ``control.force`` [N] along ``arm.directions[a]`` (directions on the sphere, both
    poles among them) for ``simulation.step_duration``.
    ``continuous``: ``Box(-1, 1, (3,))``, the tool force is ``control.force`` times the
    action, each component clipped to [-1, 1] and then the vector's norm to 1: every
    direction reaches the same largest force, ``control.force``.

    Observation space
    -----------------
    A float32 ``Box`` of ``arm.n_obs`` components, named by ``env.obs_names``
    (``layouts.SPATIAL_OBS``): joint angles q [rad] and velocities dq [rad/s], the tool's
    position [m] and velocity [m/s] (world frame), the wrist force/torque sensor [N, N m]
    and the latch (1 once the tool is in the opening; on the surface task, 1 when the last
    step's mean plate force lay in the band).  The bounds are the whole float32 range, but
    for the latch's [0, 1].

    Reward and episode end
    ----------------------
    The reward is the face's, of ``learning.reward``.  ``terminated`` at success
    (``info["is_success"]``) and when the arm blows up (the tool faster than
    ``simulation.max_tool_speed``, or MuJoCo's state not finite: ``info["blown_up"]``,
    ``info["status"]`` the face's code).  ``truncated`` after ``episodes.steps`` steps (or
    the constructor's ``max_episode_steps``); the env itself truncates, so any experiment
    passed gets its own limit, and the registered spec holds none (``gymnasium.make``'s
    ``max_episode_steps`` adds a ``TimeLimit``: the earlier limit ends the episode).

    Starts
    ------
    ``reset(seed=...)`` seeds ``self.np_random``, which draws the start from the scene's box
    of tool positions (``arm.sample_start``); the arm is posed there by inverse kinematics, at
    rest.  ``reset(options={"start": (x, y, z)})`` starts with the tool at that position [m].
    A seed also seeds the sensor noise of ``perturbation`` (``SpatialArm.seed_noise`` with
    ``[seed, NOISE_TAG]``), so that ``reset(seed=s)`` decides the whole episode.
    """

    metadata: dict[str, Any] = {"render_modes": []}

    def __init__(self, cfg: SpatialConfig | str | Path | None = None,
                 render_mode: str | None = None, *, overrides: Sequence[str] = (),
                 max_episode_steps: int | None = None):
        self.cfg = resolve_spatial(cfg, overrides)
        check_options(render_mode, max_episode_steps)
        self.render_mode = render_mode
        self.arm = SpatialArm(self.cfg, n_copies=1, draw=None)
        self.obs_names: tuple[str, ...] = tuple(self.arm.obs_names)
        self.action_space = action_space(self.cfg)
        self.observation_space = observation_space(self.arm)
        self.horizon = self.cfg.episodes.steps if max_episode_steps is None else max_episode_steps
        self._continuous = self.cfg.control.actions == "continuous"
        self._n_actions = self.cfg.control.n_actions
        self._force = self.cfg.control.force
        self._obs = np.zeros((1, self.arm.n_obs))
        self._t = 0

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        if seed is not None:
            self.arm.seed_noise(0, [seed, NOISE_TAG])
        if options and options.get("start") is not None:
            start = start_option(options["start"])
        else:
            start = self.arm.sample_start(self.np_random)
        self.arm.reset(0, start)
        self._t = 0
        self.arm.observe(self._obs)
        return self._obs[0].astype(np.float32), {"is_success": False, "blown_up": False,
                                                 "status": int(OK)}

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if self._continuous:
            act = forces(action, 1, self._force)
        else:
            act = directions(action, 1, self._n_actions)
        reward, success, status = self.arm.step(act)
        self.arm.observe(self._obs)
        self._t += 1
        ok = int(status[0]) == OK
        succeeded = bool(success[0])
        return (self._obs[0].astype(np.float32), float(reward[0]), succeeded or not ok,
                self._t >= self.horizon,
                {"is_success": succeeded, "blown_up": not ok, "status": int(status[0])})

    def render(self) -> None:
        return None


def check_threads(threads: Any, n: int) -> int:
    """``threads`` of the vector env, checked: an integer from 1 to ``num_envs`` (more than
    the CPUs is allowed, and slower)."""
    if (isinstance(threads, bool) or not isinstance(threads, int | np.integer)
            or not 1 <= threads <= n):
        raise ConfigError(f"threads {threads!r}: must be an integer from 1 (one compiled call "
                          f"per step) to num_envs = {n} (the threads that share each step)")
    return int(threads)


class SpatialVectorEnv(VectorEnv):
    """``num_envs`` copies of ``SpatialEnv``, all stepped by one compiled call per step.

    Same construction, spaces (batched), rewards, flags and ``info`` keys (as arrays, each
    with its ``_key`` mask) as ``SpatialEnv``.  Autoreset is Gymnasium 1.x's default
    ``NEXT_STEP`` (that of ``SyncVectorEnv``): the step after a copy's episode ends resets
    that copy (its action is ignored, reward 0, both flags False) and returns its first
    observation.  ``reset(seed=s)`` seeds copy i with ``s + i``, as ``SyncVectorEnv`` does,
    so that the copies see bit for bit what ``num_envs`` envs seeded ``s + i`` and stepped
    alike see (tested).  ``reset(options={"start": ...})`` takes one tool position for all
    copies, or one per copy, shape (num_envs, 3) [m].

    ``threads`` (default 1) shares each step among the calling thread and ``threads`` - 1
    workers, which claim the copies one at a time (``SpatialArm.step_forces``,
    ``sim.sharing``), so that a thread the OS deschedules holds up one copy, not a share of
    them; the result is the same bit for bit.  With more than one, the copies whose next
    episode begins are reset on the calling thread while the workers step the others (the
    step leaves them out).  ``arm`` is the face of all the copies (its ``directions``,
    ``obs_names``).
    """

    metadata: dict[str, Any] = {"render_modes": [], "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(self, cfg: SpatialConfig | str | Path | None = None, num_envs: int = 1, *,
                 overrides: Sequence[str] = (), render_mode: str | None = None,
                 max_episode_steps: int | None = None, threads: int = 1):
        if isinstance(num_envs, bool) or int(num_envs) < 1:
            raise ConfigError(f"num_envs {num_envs!r}: must be >= 1")
        self.cfg = resolve_spatial(cfg, overrides)
        check_options(render_mode, max_episode_steps)
        self.num_envs = n = int(num_envs)
        self.render_mode = render_mode
        self.threads = check_threads(threads, n)
        self.arm = SpatialArm(self.cfg, n_copies=n, threads=self.threads)
        self.obs_names: tuple[str, ...] = tuple(self.arm.obs_names)
        self.single_action_space = action_space(self.cfg)
        self.action_space = batch_space(self.single_action_space, n)
        self.single_observation_space = observation_space(self.arm)
        self.observation_space = batch_space(self.single_observation_space, n)
        self.horizon = self.cfg.episodes.steps if max_episode_steps is None else max_episode_steps
        self._continuous = self.cfg.control.actions == "continuous"
        self._n_actions = self.cfg.control.n_actions
        self._force = self.cfg.control.force
        self._obs = np.zeros((n, self.arm.n_obs))
        self._t = np.zeros(n, np.int64)
        self._autoreset = np.zeros(n, np.bool_)
        self._rngs = [seeding.np_random(None)[0] for _ in range(n)]

    def reset(self, *, seed: int | Sequence[int | None] | None = None,
              options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        n = self.num_envs
        if seed is not None:
            seeds = copy_seeds(seed, n)
            self._rngs = [seeding.np_random(s)[0] for s in seeds]
            self._np_random, self._np_random_seed = seeding.np_random(seeds[0])
            for i, s in enumerate(seeds):
                if s is not None:
                    self.arm.seed_noise(i, [s, NOISE_TAG])
        given = None if not options else options.get("start")
        if given is not None:
            a = np.asarray(given, dtype=np.float64)
            starts = np.broadcast_to(a.reshape(-1, 3) if a.size != 3 else a, (n, 3))
            for i in range(n):
                self.arm.reset(i, start_option(starts[i]))
        else:
            for i in range(n):
                self.arm.reset(i, self.arm.sample_start(self._rngs[i]))
        self._t[:] = 0
        self._autoreset[:] = False
        self.arm.observe(self._obs)
        z = np.zeros(n, np.bool_)
        return self._obs.astype(np.float32), self._info(z, z, np.full(n, OK, np.int64))

    def step(self, actions: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray,
                                          dict[str, Any]]:
        n = self.num_envs
        if self._continuous:
            act = forces(actions, n, self._force)
        else:
            act = directions(actions, n, self._n_actions)
        resetting = np.flatnonzero(self._autoreset)

        def begin_episodes() -> None:  # of the copies the shared step leaves out
            for i in resetting:
                self.arm.reset(int(i), self.arm.sample_start(self._rngs[i]))

        reward, success, status = (x.copy() for x in self.arm.step_forces(
            self.arm.forces_of(act), ~self._autoreset, begin_episodes))
        self.arm.observe(self._obs)
        self._t += 1
        self._t[resetting] = 0
        reward[resetting] = 0.0
        success[resetting] = False
        status[resetting] = OK
        blown = status != OK
        terminated = success | blown
        truncated = self._t >= self.horizon
        truncated[resetting] = False
        self._autoreset = terminated | truncated
        return (self._obs.astype(np.float32), reward, terminated, truncated,
                self._info(success, blown, status))

    def close_extras(self, **kwargs: Any) -> None:
        self.arm.close()

    def _info(self, success: np.ndarray, blown: np.ndarray, status: np.ndarray
              ) -> dict[str, Any]:
        every = np.ones(self.num_envs, np.bool_)
        return {"is_success": success, "_is_success": every, "blown_up": blown,
                "_blown_up": every, "status": status, "_status": every}
