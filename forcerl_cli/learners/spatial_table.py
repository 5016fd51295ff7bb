"""The tabular Q-learner of a spatial experiment: a Q-table over 3-D tool-position bins.

The state is the tool's bin in a 3-D grid and the latch (``rl.spatial_task.ToolGrid``:
the grid is documented there); on the surface task with ``learning.slide_bins`` > 1 also
the bin of the distance slid.  Training reads that distance from the arm's carry (the
counter of the success test); the greedy policy (``table_policy``) sees observations only,
so it counts the distance itself: the observed tool's displacement from the step before,
summed while the observed latch (on this task: the last step's force was in band) is on, and
0 while it is off, as the carry counts it (the carry sums the path of a step's substeps, this
the straight line between its ends: they agree within a millimetre over a slide of the
preset, ``tests/test_spatial_table.py``).

Training runs ``N_COPIES`` copies of the arm (``sim.spatial.SpatialArm``) stepped together
in one compiled call per learning step.  Each copy runs its own episode; a copy whose
episode ends begins the next one at once (a start from ``arm.sample_start`` with the
run's generator).  The order of everything random and of every update is fixed: at each
step the copies choose their actions in copy order (epsilon-greedy: one draw, and one more
for a random action), the arm steps, then the copies are updated in copy order (Q-learning
with ``learning.alpha`` / ``learning_rate``, ``gamma`` and the success rule ``terminal``, on
the face's reward, which holds ``success_bonus`` at success), and copies whose episode
ended draw their new starts in copy order.
The training stops after the first step that completes the requested episodes; episodes
completed in that step beyond the request wait in the checkpoint (their rows come first
in the next session), and the copies' episodes in flight are saved with the arm's state,
so the same seed gives the same table bit for bit, and a resumed run is one longer run.
The k-th row of ``episodes.csv`` is the k-th completed episode; its epsilon is that of
the episode's start (``learning.epsilon_at`` of the count of episodes begun before it).

A perturbation factor given as a range is drawn per episode (domain randomisation:
``sim.spatial.sample_draw`` with the run's generator, after the episode's noise seeding and
before its start), and the draws of the episodes in flight are in the checkpoint.  Episode
k's sensor noise comes from its own stream, seeded by [seed, ``NOISE_TAG``, k]; the noise
of an episode in flight at a checkpoint restarts from its seed on resume (the only place a
resumed run may differ from one longer run, and only with noise).

A step in which a copy's tool exceeds ``simulation.max_tool_speed`` (blown up) ends that
copy's episode without an update; the episode's row is a failure.

The checkpoint is ``qtable.npz`` (as the planar table's, another ``format``): Q, visits,
guide, the generator's state, the copies' episodes and arm states, every member checked on
read (dtype, shape against the config, finite values, ranges).
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from forcerl_cli import __version__
from forcerl_cli.config import SB3_SECTION
from forcerl_cli.config.spatial import SpatialConfig
from forcerl_cli.errors import CheckpointError, ConfigError
from forcerl_cli.evaluation.during_training import next_eval
from forcerl_cli.io import checks
from forcerl_cli.io.storage import CONFIG_FILE, EPISODES_FILE, QTABLE_FILE, atomic_open
from forcerl_cli.learners.base import Chunk, EpisodeFilter, episode_rows
from forcerl_cli.learners.qtable import changed_keys, resume_config, saved_generator
from forcerl_cli.rl.spatial_task import ToolGrid, q_update, table_shape
from forcerl_cli.sim.layouts import OK, SC_SLID

FORMAT = "spatial-table-1"
N_COPIES = 16
"""copies of the arm stepped together (throughput per compiled call)"""
NOISE_TAG = 0x5EC
"""episode k's sensor noise (a copy's) comes from the stream [seed, NOISE_TAG, k]"""
CHUNK_SECONDS = 0.5
"""a chunk of episode rows goes to the training loop at least this often (signals, sinks)"""

# the copies' episodes in flight: one row per copy (``carry`` in the checkpoint)
CARRY = ("active", "state", "steps", "reward_sum", "succeeded", "epsilon")
K_ACTIVE, K_STATE, K_STEPS, K_REWARD_SUM, K_SUCCEEDED, K_EPSILON = range(len(CARRY))
# a completed episode's row before it is counted (``pending`` in the checkpoint)
PENDING = ("mean_reward", "steps", "success", "epsilon")


class SpatialTableLearner:
    """Q-learning over ``ToolGrid`` states on ``N_COPIES`` copies of the arm."""

    def __init__(self, cfg: SpatialConfig):
        if cfg.control.actions != "discrete":
            raise ConfigError(f"control.actions = {cfg.control.actions!r}: the table needs "
                              "discrete actions (control.actions: discrete)")
        self.cfg = cfg
        self.grid = ToolGrid.of(cfg)
        n_s, n_a = self.grid.n_states, cfg.control.n_actions
        self.rng = np.random.Generator(np.random.PCG64(cfg.seed))
        self.Q = np.zeros((n_s, n_a))
        self.visits = np.zeros((n_s, n_a), np.int64)
        self.guide = self.rng.integers(0, n_a, size=n_s).astype(np.int64)  # as the planar
        self.episodes_done = 0
        self.started = 0
        self.substeps = 0
        self.env_steps = 0
        self.filter = EpisodeFilter(cfg)  # type: ignore[arg-type]
        self.carry = np.zeros((N_COPIES, len(CARRY)))
        self.pending = np.zeros((0, len(PENDING)))
        self.arm_states = np.zeros((0, 0))
        self.factors = tuple(type(cfg.perturbation).__dataclass_fields__)
        self.draws = np.zeros((N_COPIES, len(self.factors)))
        """each copy's perturbation draw (``factors`` order), when any factor is a range"""
        self.arm: Any = None
        self._obs: np.ndarray | None = None

    # -- the seam ---------------------------------------------------------------------------
    @classmethod
    def load(cls, folder: Path, cfg: SpatialConfig) -> SpatialTableLearner:
        """The checkpoint of ``folder``, trained under ``cfg`` (``load_checkpoint``)."""
        learner = cls(cfg)
        path = Path(folder) / QTABLE_FILE
        if path.exists():
            learner._restore(path)
        return learner

    @property
    def filtered(self) -> tuple[float, float]:
        return self.filter.filtered, self.filter.heavy

    def start(self, folder: Path) -> None:
        self._build_arm()

    def train(self, n: int, take: Callable[[Chunk], bool], every: int | None) -> None:
        target = self.episodes_done + n
        self._build_arm()
        while self.episodes_done < target:
            at = next_eval(self.episodes_done, every)  # a chunk ends at each evaluation
            end = target if at is None else min(target, at)
            t0, rows = time.perf_counter(), self._count_pending(end)
            while self.episodes_done < end and time.perf_counter() - t0 < CHUNK_SECONDS:
                self._step()
                rows += self._count_pending(end)
            if not take(Chunk(episode_rows(rows), time.perf_counter() - t0)):
                return

    def save(self, folder: Path) -> dict[str, Any]:
        """``qtable.npz``, atomically (no pickle)."""
        states = (np.stack([self.arm.state(i) for i in range(N_COPIES)])
                  if self.arm is not None else self.arm_states)
        arrays = {
            "format": np.array(FORMAT), "forcerl_version": np.array(__version__),
            "config_fingerprint": np.array(self.cfg.fingerprint()),
            "resume_config": np.array(json.dumps(resume_config(self.cfg), sort_keys=True)),
            "Q": self.Q.reshape(table_shape(self.cfg)),
            "visits": self.visits.reshape(table_shape(self.cfg)),
            "guide": self.guide.reshape(table_shape(self.cfg)[:-1]),
            "grid_origin": np.array(self.grid.origin),
            "rng_state": np.array(json.dumps(self.rng.bit_generator.state)),
            "counts": np.array([self.episodes_done, self.started, self.substeps,
                                self.env_steps], np.int64),
            "filtered": np.array([self.filter.filtered, self.filter.heavy]),
            "carry": self.carry, "pending": self.pending, "arm_states": states,
            "draws": self.draws,
        }
        with atomic_open(Path(folder) / QTABLE_FILE) as f:
            np.savez(f, **arrays)
        return {}

    def greedy_successes(self, n_starts: int | None) -> tuple[int, int]:
        """The greedy table through the spatial test protocol (``evaluation.spatial``) on
        the first ``n_starts`` (default ``evaluation.eval_starts``) evaluation starts."""
        res = greedy_evaluation(self, n_starts)
        return res.successes, res.n_starts

    def greedy_act(self) -> Callable[[np.ndarray], np.ndarray]:
        """The greedy policy: observations (n, n_obs) -> the guide's direction indices."""
        cols = obs_columns(self.arm) if self.arm is not None else self._columns()
        return table_policy(self.guide.copy(), self.grid, cols)

    def _columns(self) -> tuple[list[int], int]:
        from forcerl_cli.sim.spatial import SpatialArm

        return obs_columns(SpatialArm(self.cfg, n_copies=1))

    def note_evaluation(self, row: dict[str, Any]) -> None:
        pass

    # -- training ---------------------------------------------------------------------------
    def _build_arm(self) -> None:
        if self.arm is not None:
            return
        from forcerl_cli.sim.sharing import default_threads
        from forcerl_cli.sim.spatial import SpatialArm

        self.arm = SpatialArm(self.cfg, n_copies=N_COPIES, threads=default_threads(N_COPIES))
        self._obs = np.zeros((N_COPIES, self.arm.n_obs))
        self._cols = obs_columns(self.arm)
        for i in range(len(self.arm_states)):
            if self.carry[i, K_ACTIVE]:
                if self.cfg.perturbation.randomised:
                    self.arm.set_draw(i, dict(zip(self.factors, self.draws[i].tolist(),
                                                  strict=True)))
                self.arm.set_state(i, self.arm_states[i])

    def _states(self) -> np.ndarray:
        obs = self._obs
        assert obs is not None
        self.arm.observe(obs)
        pos, latch = self._cols
        slid = self.arm.C[:, SC_SLID] if self.grid.slide_bins > 1 else None
        return self.grid.index(obs[:, pos], obs[:, latch], slid)

    def _step(self) -> None:
        """One learning step of every copy (module docstring: the order of draws and
        updates)."""
        cfg, lr, arm, rng, c = self.cfg, self.cfg.learning, self.arm, self.rng, self.carry
        for i in range(N_COPIES):  # copies without an episode begin one
            if not c[i, K_ACTIVE]:
                c[i] = 0.0
                c[i, K_ACTIVE], c[i, K_EPSILON] = 1.0, lr.epsilon_at(self.started)
                arm.seed_noise(i, [cfg.seed, NOISE_TAG, self.started])
                self.started += 1
                if cfg.perturbation.randomised:  # domain randomisation: a draw per episode
                    from forcerl_cli.sim.spatial import sample_draw

                    draw = sample_draw(cfg, rng)
                    self.draws[i] = [draw[f] for f in self.factors]
                    arm.set_draw(i, draw)
                arm.reset(i, arm.sample_start(rng))
        s = self._states()
        n_act = cfg.control.n_actions
        actions = np.zeros(N_COPIES, np.int64)
        for i in range(N_COPIES):
            if rng.random() > c[i, K_EPSILON]:
                actions[i] = self.guide[s[i]]
            else:
                actions[i] = min(int(rng.random() * n_act), n_act - 1)
        reward, success, status = arm.step(actions)
        self.substeps += N_COPIES * cfg.simulation.substeps
        self.env_steps += N_COPIES
        s2 = self._states()
        ended = []
        for i in range(N_COPIES):
            c[i, K_STEPS] += 1
            blown = int(status[i]) != OK
            if not blown:  # the face's reward holds success_bonus at success
                r = float(reward[i])
                q_update(cfg, self.Q, self.visits, self.guide, int(s[i]), int(actions[i]), r,
                         int(s2[i]), bool(success[i]))
                c[i, K_REWARD_SUM] += r - lr.success_bonus if success[i] else r
            if success[i] and not blown:
                c[i, K_SUCCEEDED] = 1.0
            if blown or success[i] or c[i, K_STEPS] >= cfg.episodes.steps:
                steps = c[i, K_STEPS]
                ended.append((c[i, K_REWARD_SUM] / steps, steps, c[i, K_SUCCEEDED],
                              c[i, K_EPSILON]))
                c[i, K_ACTIVE] = 0.0
        if ended:
            self.pending = np.concatenate([self.pending, np.array(ended)])

    def _count_pending(self, end: int) -> list[tuple[float, ...]]:
        """Rows of completed episodes, counted up to episode ``end`` (the rest wait)."""
        k = max(0, min(len(self.pending), end - self.episodes_done))
        rows = []
        for mean_r, steps, ok, eps in self.pending[:k]:
            self.episodes_done += 1
            f1, f2 = self.filter.add(float(mean_r))
            rows.append((self.episodes_done, mean_r, f1, f2, eps, steps, ok))
        self.pending = self.pending[k:]
        return rows

    # -- the checkpoint ---------------------------------------------------------------------
    def _restore(self, path: Path) -> None:
        cfg, shape = self.cfg, table_shape(self.cfg)
        data = checks.read_npz(path, _SPEC, {
            "Q": shape, "visits": shape, "guide": shape[:-1], "grid_origin": (3,),
            "counts": (4,), "filtered": (2,), "carry": (N_COPIES, len(CARRY)),
            "pending": (-1, len(PENDING))}, what="spatial Q-table")
        missing = [k for k in _SPEC if k not in data and k != "draws"]
        if missing:
            raise CheckpointError(f"{path}: not a forcerl spatial Q-table (missing "
                                  f"{', '.join(missing)})")
        if str(data["format"]) != FORMAT:
            raise CheckpointError(f"{path}: format = {str(data['format'])!r}, this forcerl "
                                  f"reads {FORMAT!r}")
        _check_trained_under(path, data, cfg)
        if tuple(data["grid_origin"].tolist()) != self.grid.origin:
            raise CheckpointError(f"{path}: tool grid origin {data['grid_origin'].tolist()} "
                                  f"does not match the one the run's seed gives "
                                  f"({list(self.grid.origin)}); was the seed changed?")
        n_s, n_a = self.grid.n_states, cfg.control.n_actions
        Q = np.ascontiguousarray(data["Q"], np.float64).reshape(n_s, n_a)
        visits = data["visits"].reshape(n_s, n_a)
        guide = data["guide"].reshape(n_s)
        if visits.size and (visits.min() < 0 or visits.max() > np.iinfo(np.int64).max):
            raise CheckpointError(f"{path}: visits holds counts outside [0, 2^63)")
        if guide.size and (guide.min() < 0 or guide.max() >= n_a):
            raise CheckpointError(f"{path}: guide holds actions outside [0, {n_a})")
        counts = data["counts"]
        carry, pending, filt = data["carry"], data["pending"], data["filtered"]
        for name, arr in (("Q", Q), ("carry", carry), ("pending", pending),
                          ("filtered", filt)):
            if not np.isfinite(arr).all():
                raise CheckpointError(f"{path}: {name} holds non-finite values")
        done, started = int(counts[0]), int(counts[1])
        active = carry[:, K_ACTIVE]
        if counts.min() < 0 or started != done + len(pending) + int(active.sum()) or \
                not np.isin(active, (0.0, 1.0)).all():
            raise CheckpointError(f"{path}: inconsistent episode counts {counts.tolist()} "
                                  f"(pending {len(pending)}, in flight {int(active.sum())})")
        states = data["arm_states"]
        if active.any() and (states.ndim != 2 or len(states) != N_COPIES
                             or not np.isfinite(states).all()):
            raise CheckpointError(f"{path}: arm_states of shape {states.shape} does not hold "
                                  f"{N_COPIES} finite arm states")
        self.Q, self.guide = Q, np.ascontiguousarray(guide, np.int64)
        self.visits = np.ascontiguousarray(visits, np.int64)
        self.rng = saved_generator(path, data)
        self.episodes_done, self.started = done, started
        self.substeps, self.env_steps = int(counts[2]), int(counts[3])
        self.filter = EpisodeFilter(cfg, float(filt[0]), float(filt[1]))  # type: ignore
        self.carry = np.ascontiguousarray(carry, np.float64)
        self.pending = np.ascontiguousarray(pending, np.float64)
        self.arm_states = np.ascontiguousarray(states, np.float64)
        if cfg.perturbation.randomised:
            draws = data.get("draws", np.zeros((0, 0)))
            if draws.shape != self.draws.shape or not np.isfinite(draws).all():
                raise CheckpointError(f"{path}: draws of shape {draws.shape}: expected "
                                      f"{self.draws.shape} finite perturbation draws")
            self.draws = np.ascontiguousarray(draws, np.float64)


_SPEC: checks.Spec = {
    "format": ("U", 0), "forcerl_version": ("U", 0), "config_fingerprint": ("U", 0),
    "resume_config": ("U", 0), "Q": ("f", None), "visits": ("iu", None),
    "guide": ("iu", None), "grid_origin": ("f", 1), "rng_state": ("U", 0),
    "counts": ("iu", 1), "filtered": ("f", 1), "carry": ("f", 2), "pending": ("f", 2),
    "arm_states": ("f", 2), "draws": ("f", 2),
}


def obs_columns(arm: Any) -> tuple[list[int], int]:
    """The observation's tool-position columns and its latch column, by name."""
    names = list(arm.obs_names)
    pos = [names.index(n) for n in ("tool_x", "tool_y", "tool_z")]
    return pos, names.index("latch")


def table_policy(guide: np.ndarray, grid: ToolGrid,
                 cols: tuple[list[int], int]) -> Callable[[np.ndarray], np.ndarray]:
    """The greedy policy of a table's ``guide``: observations (n, n_obs) -> direction
    indices; with slide bins it counts the distance slid from the observations it is given,
    one call per step of the same n copies (module docstring), and starts the count again
    where the latch is off (as at every start on the surface task) or n changes."""
    pos, latch = cols
    if grid.slide_bins == 1:
        return lambda obs: guide[grid.index(obs[:, pos], obs[:, latch])]
    last: list[np.ndarray] = []  # the previous call's tool positions (n, 3), distances (n,)

    def act(obs: np.ndarray) -> np.ndarray:
        x, on = obs[:, pos], obs[:, latch] > 0.5
        if not last or last[0].shape != x.shape:
            last[:] = [x, np.zeros(len(x))]
        slid = np.where(on, last[1] + np.linalg.norm(x - last[0], axis=1), 0.0)
        last[:] = [x, slid]
        return guide[grid.index(x, on, slid)]

    return act


def _check_trained_under(path: Path, data: dict[str, Any], cfg: SpatialConfig) -> None:
    saved = checks.parse_json(path, str(data["resume_config"]))
    if not isinstance(saved, dict):
        raise CheckpointError(f"{path}: resume_config is not a mapping")
    changed = [k for k in changed_keys(saved, cfg)
               if k.split(".")[0] != SB3_SECTION]  # the table never reads sb3
    shown = ", ".join(changed[:8]) + (" ..." if len(changed) > 8 else "")
    found, want = str(data["config_fingerprint"]), cfg.fingerprint()
    if found != want:
        raise CheckpointError(f"{path}: config fingerprint {found} does not match the run's "
                              f"config.yaml ({want}); the Q-table was trained on another "
                              "scene, controller or bins" + (f" (changed: {shown})"
                                                            if changed else ""))
    if changed:
        raise CheckpointError(
            f"{path.parent / CONFIG_FILE}: edited since the checkpoint was written "
            f"(changed: {shown}); a run continues only under the config it was trained "
            "with (train a new run for other values)")


def check_rows(folder: Path, learner: SpatialTableLearner) -> None:
    """``episodes.csv`` holds at least the checkpoint's episodes."""
    from forcerl_cli.io.storage import count_episode_rows

    rows = count_episode_rows(folder)
    if rows < learner.episodes_done:
        raise CheckpointError(f"{Path(folder) / EPISODES_FILE}: {rows} episode rows, but the "
                              f"checkpoint has episodes_done = {learner.episodes_done}")


def greedy_evaluation(learner: SpatialTableLearner, n_starts: int | None) -> Any:
    """The greedy table's ``evaluation.spatial.SpatialResult`` on the first ``n_starts``
    (default ``evaluation.eval_starts``) evaluation starts."""
    from forcerl_cli.evaluation.spatial import evaluate_spatial_policy

    n = learner.cfg.evaluation.eval_starts if n_starts is None else n_starts
    return evaluate_spatial_policy(learner.cfg, learner.greedy_act(), n_starts=n,
                                   name="greedy")


def is_spatial_run(folder: Path) -> bool:
    """The run folder's ``config.yaml`` is a spatial experiment (a ``scene`` section)."""
    from forcerl_cli.config import read_yaml
    from forcerl_cli.config.spatial import is_spatial_mapping
    from forcerl_cli.errors import ForcerlError

    path = Path(folder) / CONFIG_FILE
    if not path.is_file():
        return False
    try:
        return is_spatial_mapping(read_yaml(path))
    except ForcerlError:
        return False  # the planar path reports the broken file


def load_run(folder: Path) -> tuple[SpatialConfig, SpatialTableLearner | None]:
    """The config and the table of a spatial run folder, checked (None for another
    learner's run); a folder with nothing trained (its config only: a planned seed)
    starts at episode 0."""
    from forcerl_cli.config import load_experiment
    from forcerl_cli.config.spatial import is_spatial
    from forcerl_cli.io.storage import count_episode_rows

    folder = Path(folder)
    path = folder / CONFIG_FILE
    try:
        cfg = load_experiment(path)
    except ConfigError as exc:
        first = exc.problems[0].removeprefix(f"{path}: ")
        raise CheckpointError(f"{path}: invalid: {first}") from None
    if not is_spatial(cfg):
        raise CheckpointError(f"{path}: not a spatial experiment")
    if cfg.learning.algorithm != "q_learning":
        return cfg, None
    if not (folder / QTABLE_FILE).exists() and count_episode_rows(folder):
        raise CheckpointError(f"{folder / QTABLE_FILE}: missing, but {EPISODES_FILE} holds "
                              "trained episodes")
    learner = SpatialTableLearner.load(folder, cfg)
    check_rows(folder, learner)
    return cfg, learner
