"""``WallPushVectorEnv``: many copies of ``WallPushEnv`` stepped in one compiled call."""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from forcerl_cli.config import ExperimentConfig
from forcerl_cli.envs.wallpush import (
    check_observation,
    observation_space,
    resolve_config,
    start_pose,
    warn_if_limit_is_not_steps,
)
from forcerl_cli.errors import ConfigError
from forcerl_cli.registration import DEFAULT_MAX_EPISODE_STEPS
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
    OK,
    S_Q1,
    S_Q2,
)
from forcerl_cli.sim.sharing import Workers

UNIFORMS = 64
"""uniform numbers drawn at a time per copy for its random starts (an even number: a start
tries a pose of two); a start takes about 2-8"""

INFO_KEYS = {"x": EV_X, "y": EV_Y, "vx": EV_VX, "vy": EV_VY, "fx": EV_FX, "fy": EV_FY}
"""the float ``info`` keys and their event slots; the single env writes the same keys as a
dict literal (a table there costs 0.6 us more per step), and
``tests/test_env.py`` checks every key of 16 single envs against this env's"""


def copy_seeds(seed: int | Sequence[int | None], n: int) -> list[int | None]:
    """The seeds of a vector env's ``n`` copies for ``reset(seed=...)``: ``seed + i`` for an
    integer, else the sequence as given, one per copy (a wrong count is one line)."""
    seeds = [seed + i for i in range(n)] if isinstance(seed, int) else list(seed)
    if len(seeds) != n:
        raise ConfigError(f"reset seed: {len(seeds)} seeds for {n} envs")
    return seeds


@dataclasses.dataclass
class SteppingChooser:
    """Chooses, from measured step times, whether the vector env steps its copies with the
    serial kernel or the threaded one; the two give the same result bit for bit, so the choice
    changes only the speed.

    The threaded kernel wins on idle CPUs and loses badly when another process holds one of
    them: each step then waits for a thread the OS has descheduled.  So the choice is measured,
    and measured again while stepping:

    - *calibration*: the two kernels take turns in blocks of at least ``block_seconds`` (the
      first step of each not counted: threads waking up), until each has run
      ``calibrate_seconds`` (a kernel measured enough takes no more turns, so a slow one costs
      a few of its steps).  The threaded kernel is chosen when its mean step time is below
      ``margin`` times the serial one's.
    - *running*: the chosen kernel runs in windows of ``window_seconds`` of stepping time.  A
      window whose mean step, times ``margin``, is slower than the other kernel's mean at the
      last calibration starts a new calibration at once, and so does the end of the re-check
      interval: ``recheck_seconds`` of stepping time, doubled by every calibration that keeps
      the choice (up to ``max_recheck_seconds``), restored by one that switches, and never
      shorter than the time the last calibration lost to the slower kernel over
      ``max_probe_share``.  So a kernel that keeps losing is tried less and less often, and
      probing it costs at most about ``max_probe_share`` of the stepping time.

    ``threaded`` says which kernel the next step takes, ``record(seconds)`` the time it took.
    Times are passed in, so that the decisions are a function of the times alone (tested with
    made-up times); the env times its kernel calls with ``time.perf_counter``.
    """

    block_seconds: float = 0.002
    calibrate_seconds: float = 0.02
    window_seconds: float = 0.25
    recheck_seconds: float = 1.0
    max_recheck_seconds: float = 32.0
    max_probe_share: float = 0.02
    margin: float = 0.95
    threaded: bool = False
    calibrating: bool = True
    means: dict[bool, float] = dataclasses.field(default_factory=dict)
    """the mean step time of each kernel (True: threaded) at the last calibration [s]"""
    switches: int = 0
    """how often the choice changed after the first calibration"""
    calibrations: int = 0
    """how many calibrations ended"""

    def __post_init__(self) -> None:
        self._interval = self.recheck_seconds
        self._start_calibration()

    def _start_calibration(self) -> None:
        self.calibrating = True
        self._sums = {False: 0.0, True: 0.0}  # counted time and steps of each kernel
        self._counts = {False: 0, True: 0}
        self._warm = {False: False, True: False}  # its uncounted first step taken
        self._steps = {False: 0, True: 0}  # all its steps in this calibration
        self._block_sum = 0.0
        self._chosen_before = self.threaded if self.means else None  # None: the first
        self.threaded = False

    def threaded_won(self, means: dict[bool, float]) -> bool:
        """Whether mean step times ``means`` choose the threaded kernel."""
        return means[True] < self.margin * means[False]

    def record(self, seconds: float) -> None:
        """The step just taken, with the kernel ``threaded`` named, took ``seconds``."""
        if self.calibrating:
            self._record_calibration(seconds)
            return
        self._window_sum += seconds
        self._window_steps += 1
        self._since_check += seconds
        if self._window_sum < self.window_seconds:
            return
        mean = self._window_sum / self._window_steps
        self._window_sum, self._window_steps = 0.0, 0
        other_was_faster = self.margin * mean > self.means[not self.threaded]
        if other_was_faster or self._since_check >= self._interval:
            self._start_calibration()

    def _measured(self, kind: bool) -> bool:
        return self._counts[kind] > 0 and self._sums[kind] >= self.calibrate_seconds

    def _record_calibration(self, seconds: float) -> None:
        kind = self.threaded
        self._steps[kind] += 1
        if not self._warm[kind]:
            self._warm[kind] = True
        else:
            self._sums[kind] += seconds
            self._counts[kind] += 1
            self._block_sum += seconds
        if self._block_sum < self.block_seconds and not self._measured(kind):
            return  # the block goes on
        self._block_sum = 0.0
        todo = [k for k in (not kind, kind) if not self._measured(k)]  # turns
        if todo:
            self.threaded = todo[0]
            return
        self._finish_calibration()

    def _finish_calibration(self) -> None:
        self.means = {k: self._sums[k] / self._counts[k] for k in (False, True)}
        self.threaded = self.threaded_won(self.means)
        self.calibrations += 1
        if self._chosen_before is None or self.threaded != self._chosen_before:
            self.switches += self._chosen_before is not None
            interval = self.recheck_seconds
        else:
            interval = min(2.0 * self._interval, self.max_recheck_seconds)
        # its steps at the loser's counted mean: a first call that compiled does not count
        loser = not self.threaded
        lost = self._steps[loser] * (self.means[loser] - self.means[self.threaded])
        self._interval = max(interval, lost / self.max_probe_share)
        self.calibrating = False
        self._window_sum, self._window_steps, self._since_check = 0.0, 0, 0.0


def check_threads(threads: Any) -> int | None:
    """``threads`` of the vector env, checked: None, or an integer in [1, thread_count()]."""
    top = kernels.thread_count()
    ok = threads is None or (isinstance(threads, int | np.integer)
                             and not isinstance(threads, bool) and 1 <= threads <= top)
    if not ok:
        raise ConfigError(f"threads {threads!r}: must be None (measure and choose) or an "
                          f"integer from 1 (serial) to {top} (NUMBA_NUM_THREADS)")
    return None if threads is None else int(threads)


class WallPushVectorEnv(VectorEnv):
    """``num_envs`` independent arms of ``WallPushEnv``, all stepped by one compiled call.

    Same construction keywords, spaces (batched), rewards, flags and info keys (as arrays,
    each with its ``_key`` mask) as ``WallPushEnv``; see its docstring for the manual.
    Gymnasium 1.x next-step autoreset: the step after an episode ends resets that copy
    (its action is ignored, reward 0, both flags False) and returns its first observation.

    ``reset(seed=s)`` seeds copy i with ``s + i``, as ``gymnasium.vector.SyncVectorEnv``
    does, so the copies see exactly what ``num_envs`` single envs seeded ``s + i`` see.
    ``reset(options={"q": (q1, q2)})`` (or one pose per copy, shape (num_envs, 2)) starts
    at rest at given poses [rad].

    Episodes are truncated after ``max_episode_steps``, else ``episodes.steps``.
    ``gymnasium.make_vec`` passes the registered limit when given none (as its ``sync`` mode,
    whose copies ``gymnasium.make`` wraps in ``TimeLimit``, does), with the warning of
    ``WallPushEnv`` when that is not the experiment's ``episodes.steps``; ``env.spec`` then
    carries the limit in use.

    ``threads`` says how the copies are stepped, with the same result bit for bit either way:
    1 steps them one after the other on the calling thread; k > 1 spreads them over k of
    numba's threads (at most ``NUMBA_NUM_THREADS``, default one per CPU); None (the default)
    measures both while stepping and keeps the faster (``SteppingChooser``), measuring again
    from time to time, so that a busy machine, where a thread of the threaded kernel waits for
    a CPU at every step, makes it step serially.  Fewer than ``kernels.PARALLEL_MIN_COPIES``
    copies, or one numba thread, step serially under None.  ``chooser`` is that
    ``SteppingChooser`` (None when nothing is chosen), ``stepping_threads`` the number of
    threads the next step uses.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10,
                "autoreset_mode": AutoresetMode.NEXT_STEP}
    _spec: Any = None

    def __init__(self, num_envs: int = 1, cfg: ExperimentConfig | None = None, *,
                 experiment: str | Path | None = None, overrides: Sequence[str] = (),
                 observation: str = "discrete", render_mode: str | None = None,
                 max_episode_steps: int | None = None, threads: int | None = None):
        if int(num_envs) < 1:
            raise ConfigError(f"num_envs {num_envs!r}: must be >= 1")
        self.cfg = resolve_config(cfg, experiment, overrides)
        self.observation_mode = check_observation(observation)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ConfigError(f"render_mode {render_mode!r}: must be rgb_array or None")
        if max_episode_steps is not None and max_episode_steps < 1:
            raise ConfigError(f"max_episode_steps {max_episode_steps!r}: must be >= 1")
        self.num_envs = n = int(num_envs)
        self.render_mode = render_mode
        self.metadata = dict(self.metadata,
                             render_fps=max(1, round(1.0 / self.cfg.simulation.step_duration)))
        from gymnasium import spaces

        self.single_action_space = spaces.Discrete(self.cfg.control.n_actions)
        self.action_space = batch_space(self.single_action_space, n)
        self.single_observation_space = observation_space(self.cfg, observation)
        self.observation_space = batch_space(self.single_observation_space, n)
        self.horizon = self.cfg.episodes.steps if max_episode_steps is None else max_episode_steps
        self._p = np.tile(kernels.pack(self.cfg), (n, 1))  # one row per copy
        self._nsub = self.cfg.simulation.substeps_per_step
        self._n_actions = self.cfg.control.n_actions
        self._bonus = self.cfg.learning.success_bonus
        self._end_on_success = self.cfg.learning.terminal != "continue"
        self._continuous = observation == "continuous"
        self._st = np.zeros((n, N_STATE))
        self._ev = np.zeros((n, N_EV))
        self._obs = np.zeros((n, N_OBS))
        self._t = np.zeros(n, np.int64)
        self._autoreset = np.zeros(n, np.bool_)
        self._rngs: list[np.random.Generator] = [seeding.np_random(None)[0] for _ in range(n)]
        # each copy's next uniform numbers, drawn from its Generator in bulk (``_draw_start``)
        self._uniforms = np.empty((n, UNIFORMS))
        self._used = np.full(n, UNIFORMS)
        # many copies on several CPUs: serial or threaded, the same result bit for bit
        self.threads = check_threads(threads)
        self._serial_step = kernels.env_vector_step
        self._threaded_step = self._shared_step
        self._workers: Workers | None = None
        # a step's inputs and outputs, the same arrays each step (the workers hold them)
        self._actions, self._resetting = np.zeros(n, np.int64), np.zeros(n, np.bool_)
        self._reward = np.zeros(n)
        self._terminated, self._truncated = np.zeros(n, np.bool_), np.zeros(n, np.bool_)
        self._args = (self._p, self._st, self._actions, self._resetting, self._nsub, self._t,
                      self.horizon, self._bonus, self._end_on_success, self._ev, self._obs,
                      self._reward, self._terminated, self._truncated)
        if self.cfg.simulation.engine == "mujoco":  # the same steps on MuJoCo (docs/engines.md)
            from forcerl_cli.sim.mujoco_engine import MujocoVector

            on_mujoco = MujocoVector(self.cfg, n, self.threads or kernels.thread_count())
            self._serial_step = on_mujoco.serial_step
            self._threaded_step = on_mujoco.threaded_step
        self.chooser = (SteppingChooser() if self.threads is None and kernels.use_parallel(n)
                         else None)

    @property  # type: ignore[override]
    def spec(self) -> Any:
        """The ``EnvSpec`` of ``gymnasium.make_vec`` (None otherwise), with the env's limit."""
        return self._spec

    @spec.setter
    def spec(self, spec: Any) -> None:
        if spec is not None and spec.max_episode_steps != self.horizon:
            # make_vec copies the registered limit, even when it passed another to the env
            spec = dataclasses.replace(spec, max_episode_steps=self.horizon)
        self._spec = spec
        if spec is not None and self.horizon == DEFAULT_MAX_EPISODE_STEPS:
            warn_if_limit_is_not_steps(self.cfg, self.horizon)  # make_vec's own, or asked for

    def reset(self, *, seed: int | Sequence[int | None] | None = None,
              options: dict[str, Any] | None = None) -> tuple[Any, dict[str, Any]]:
        n = self.num_envs
        if seed is not None:
            seeds = copy_seeds(seed, n)
            self._rngs = [seeding.np_random(s)[0] for s in seeds]
            self._used[:] = UNIFORMS  # nothing drawn from the new Generators yet
            self._np_random, self._np_random_seed = seeding.np_random(seeds[0])
        q = None if not options else options.get("q")
        if q is not None:
            poses = np.asarray(q, dtype=np.float64)
            poses = np.broadcast_to(poses.reshape(-1, 2) if poses.size != 2 else poses, (n, 2))
            for i in range(n):
                self._st[i] = 0.0  # at rest, outside the recess, no command yet
                self._st[i, S_Q1], self._st[i, S_Q2] = start_pose(self.cfg, poses[i])
        else:
            for i in range(n):
                self._draw_start(i)
        self._t[:] = 0
        self._autoreset[:] = False
        step_none = np.zeros(n, np.bool_)
        kernels.env_step_many(self._p, self._st, np.zeros(n, np.int64), step_none, 0,
                              self._ev, self._obs)
        self._ev[:, EV_SUCCESS], self._ev[:, EV_STATUS] = 0.0, OK
        return self._observation(), self._info()

    def step(self, actions: Any) -> tuple[Any, np.ndarray, np.ndarray, np.ndarray,
                                          dict[str, Any]]:
        n = self.num_envs
        a, resetting, args = self._actions, self._resetting, self._args
        a[:] = np.asarray(actions, dtype=np.int64).reshape(n)
        resetting[:] = self._autoreset
        for i in np.flatnonzero(resetting):
            self._draw_start(i)
        chooser = self.chooser
        if chooser is None:
            bad = (self._serial_step if (self.threads or 1) == 1 else self._threaded_step)(*args)
        else:
            t0 = time.perf_counter()
            bad = (self._threaded_step if chooser.threaded else self._serial_step)(*args)
            chooser.record(time.perf_counter() - t0)
        if bad >= 0:
            raise ValueError(f"actions[{bad}] = {a[bad]}: must be an integer in "
                             f"[0, {self._n_actions})")
        terminated, truncated = self._terminated.copy(), self._truncated.copy()
        self._autoreset = terminated | truncated
        return self._observation(), self._reward.copy(), terminated, truncated, self._info()

    def _shared_step(self, *args: Any) -> int:
        """``env_vector_step`` on ``threads`` threads that claim chunks of the copies
        (``sim.sharing``): a descheduled thread holds up its chunk, not the step.  The
        workers start at the first such step, on the env's own arrays (``args``)."""
        if self._workers is None:  # threads >= 2 here (1 and a single CPU step serially)
            self._workers = Workers(self.threads or kernels.thread_count(), self.num_envs,
                                    kernels.env_vector_serve, args)
        w = self._workers
        bad = kernels.env_vector_step_shared(*args, w.ctl, w.next_tag())
        w.check()
        return bad

    def close_extras(self, **kwargs: Any) -> None:
        if self._workers is not None:
            self._workers.close()
            self._workers = None

    def _draw_start(self, i: int) -> None:
        """Copy i's random start, as ``kernels.sample_start`` with its Generator would draw it:
        from the same numbers, drawn ``UNIFORMS`` at a time (``kernels.sample_start_from``)."""
        tries = kernels.MAX_START_TRIES
        u, used = self._uniforms[i], int(self._used[i])
        while True:
            if used == UNIFORMS:
                u[:], used = self._rngs[i].random(UNIFORMS), 0
            after = kernels.sample_start_from(self._p[i], u, used, tries, self._st[i])
            if after >= 0:
                self._used[i] = after
                return
            tries -= (UNIFORMS - used) // 2
            used = UNIFORMS

    @property
    def stepping_threads(self) -> int:
        """The number of threads the next step uses: 1 (serial) or the threaded kernel's."""
        if self.chooser is None:
            return self.threads or 1
        return kernels.thread_count() if self.chooser.threaded else 1

    @property
    def params(self) -> np.ndarray:
        """The packed kernel parameters, one row per copy (``kernels.pack``; shape
        (num_envs, N_PARAMS)).  Writing a row changes that copy's physics from its next step
        (e.g. a perturbation per episode); the config ``cfg`` stays as it was."""
        return self._p

    def render(self) -> tuple[np.ndarray, ...] | None:
        if self.render_mode != "rgb_array":
            return None
        from forcerl_cli.envs.render import draw

        return tuple(draw(self.cfg, float(s[0]), float(s[1]), e[EV_LATCH] != 0.0)
                     for s, e in zip(self._st, self._ev, strict=True))

    def _observation(self) -> np.ndarray:
        if self._continuous:
            return self._obs.astype(np.float32)
        return self._ev[:, EV_STATE].astype(np.int64)

    def _info(self) -> dict[str, Any]:
        ev = self._ev.copy()  # one copy per step; the values are views into it
        every = np.ones(self.num_envs, np.bool_)  # each copy reports every key (the masks)
        info: dict[str, Any] = {
            "success": ev[:, EV_SUCCESS] != 0.0, "in_recess": ev[:, EV_LATCH] != 0.0,
            "blown_up": ev[:, EV_STATUS] != OK, "state": ev[:, EV_STATE].astype(np.int64)}
        for key, slot in INFO_KEYS.items():
            info[key] = ev[:, slot]
        for key in list(info):
            info["_" + key] = every
        return info
