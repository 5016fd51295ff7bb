"""The run folder: the one owner of a training run's files, lock and status.

Layout of ``runs/<experiment>/<YYYYmmdd-HHMMSS>-s<seed>/`` (docs/storage.md):

===============  ===========================================================
config.yaml      the resolved experiment (every key, defaults filled in)
command.txt      the command lines that produced and extended the run
run.json         one schema for every learner and command (``RUN_KEYS``)
episodes.csv     one row per training episode (``layouts.EPISODES``)
evaluations.csv  the greedy evaluation during training (``runs.evaluations``)
learner files    ``qtable.npz`` for the table, ``sb3_checkpoint.npz`` for SB3
===============  ===========================================================

``RunFolder.create`` / ``create_at`` / ``open`` take the folder's lock (``io.lock.RunLock``)
and hold it until the ``with`` block ends.  Every file is written atomically through
``io.storage``; a learner writes its own files when the folder checkpoints it.  The
status moves only along ``_ALLOWED`` (``set_status`` refuses the rest).
"""

from __future__ import annotations

import contextlib
from enum import StrEnum
from pathlib import Path
from typing import Any

import numpy as np

from forcerl_cli import __version__
from forcerl_cli.config import ExperimentConfig, is_spatial
from forcerl_cli.errors import ForcerlError
from forcerl_cli.io import storage
from forcerl_cli.io.lock import RunLock
from forcerl_cli.learners.base import Learner
from forcerl_cli.runs.evaluations import (
    EVALUATIONS_FILE,
    append_evaluations,
    truncate_evaluations,
)


class RunStatus(StrEnum):
    """Where a run is in its life (run.json ``status``)."""

    CREATED = "created"
    RUNNING = "running"
    COMPLETED = "completed"
    INTERRUPTED = "interrupted"
    FAILED = "failed"

    @classmethod
    def parse(cls, text: Any) -> RunStatus:
        """A run.json status; ``not started`` (written by forcerl before 0.x) is CREATED."""
        return cls.CREATED if text in (None, "not started") else cls(str(text))

    @classmethod
    def of_all(cls, statuses: Any) -> RunStatus:
        """COMPLETED when every run completed, else INTERRUPTED (a group, a study)."""
        return cls.COMPLETED if all(s == cls.COMPLETED for s in statuses) else cls.INTERRUPTED


_ALLOWED: dict[RunStatus, frozenset[RunStatus]] = {
    RunStatus.CREATED: frozenset({RunStatus.CREATED, RunStatus.RUNNING, RunStatus.FAILED}),
    RunStatus.RUNNING: frozenset({RunStatus.RUNNING, RunStatus.COMPLETED,
                                  RunStatus.INTERRUPTED, RunStatus.FAILED}),
    RunStatus.COMPLETED: frozenset({RunStatus.RUNNING}),
    RunStatus.INTERRUPTED: frozenset({RunStatus.RUNNING, RunStatus.FAILED}),
    RunStatus.FAILED: frozenset({RunStatus.RUNNING}),
}

RUN_KEYS = ("forcerl_version", "experiment", "seed", "fingerprint", "algorithm", "observation",
            "engine", "status", "episodes_done", "episodes_budget", "env_steps", "substeps",
            "train_seconds", "eval_seconds", "filtered", "filtered_heavy", "created",
            "updated")
"""run.json's keys, the same for every learner and command (then ``error``,
``open_trace``, ``lost_traces`` and the learner's file digests when they apply)."""


class RunStateError(ForcerlError):
    """A status change the run's life does not allow (e.g. a completed run failing)."""


def new_info(cfg: ExperimentConfig) -> dict[str, Any]:
    """run.json of a run created now (episode 0)."""
    now = storage.now()
    values = {"forcerl_version": __version__, "experiment": cfg.name, "seed": cfg.seed,
              "fingerprint": cfg.fingerprint(), "algorithm": cfg.learning.algorithm,
              "observation": observation_name(cfg), "engine": engine_name(cfg),
              "status": RunStatus.CREATED.value,
              "episodes_done": 0, "episodes_budget": 0, "env_steps": 0, "substeps": 0,
              "train_seconds": 0.0, "eval_seconds": 0.0, "filtered": 0.0,
              "filtered_heavy": 0.0, "created": now, "updated": now}
    return {k: values[k] for k in RUN_KEYS} | robot_info(cfg)


def robot_info(cfg: ExperimentConfig) -> dict[str, Any]:
    """A spatial run's robot as run.json records it: ``{"robot": {"model": source,
    "sha256": digest of the model file}}`` (``sim.robot.Robot``); nothing for a planar run."""
    if not is_spatial(cfg):
        return {}
    from forcerl_cli.sim.robot import load_robot

    sc: Any = cfg.scene  # type: ignore[attr-defined]
    robot = load_robot(sc.model, sc.tool_site)
    return {"robot": {"model": robot.source, "sha256": robot.sha256,
                      "tool_site": sc.tool_site}}


def observation_name(cfg: ExperimentConfig) -> str:
    """run.json's ``observation``: the planar ``learning.observation``; for a spatial run
    ``tool_position`` (the table's 3-D bins) or ``vector`` (an SB3 agent's observation)."""
    if is_spatial(cfg):
        return "tool_position" if cfg.learning.algorithm == "q_learning" else "vector"
    return cfg.learning.observation


def engine_name(cfg: ExperimentConfig) -> str:
    """The physics engine a run trains on, with its version: ``native`` or ``mujoco 4.0.1``
    (docs/engines.md); a spatial run is always on MuJoCo."""
    if not is_spatial(cfg) and cfg.simulation.engine == "native":
        return "native"
    from forcerl_cli.sim.mujoco_engine import version

    return f"mujoco {version()}"


def plan(folder: Path, cfg: ExperimentConfig, command: str) -> Path:
    """A run folder with its config and command only (a seed group's seeds, written by
    the leader before any worker starts): ``create_at`` there begins it at episode 0."""
    folder = _mkdir(folder)
    storage.write_text_atomic(folder / storage.CONFIG_FILE, cfg.to_yaml())
    storage.write_text_atomic(folder / storage.COMMAND_FILE, command + "\n")
    return folder


def _mkdir(folder: Path) -> Path:
    folder = Path(folder)
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise storage.os_error(folder, exc, "cannot create the folder") from None
    return folder


RUN_FILES = (storage.CONFIG_FILE, storage.COMMAND_FILE, storage.RUN_FILE,
             storage.EPISODES_FILE, EVALUATIONS_FILE, storage.QTABLE_FILE,
             "sb3_checkpoint.npz", "model.zip", "replay_buffer.pkl")
"""The files of a run folder, none of which is ever opened through a symbolic link."""


def _refuse_links(folder: Path) -> None:
    """A run file that is a symbolic link is refused before anything reads or appends to
    it (``.lock`` and the appends open with ``O_NOFOLLOW`` too)."""
    for name in RUN_FILES:
        if (folder / name).is_symlink():
            raise storage.StorageError(f"{folder / name}: is a symbolic link; forcerl opens "
                                       "no file of a run folder through a link, replace it "
                                       "by the file")


class RunFolder:
    """One training run's folder, locked while the object is open (``with``)."""

    def __init__(self, path: Path, cfg: ExperimentConfig, info: dict[str, Any], lock: RunLock,
                 learner: Learner | None = None):
        self.path, self.cfg, self.info, self._lock = Path(path), cfg, info, lock
        self.learner = learner
        self._episodes: list[dict[str, np.ndarray]] = []
        self._evaluations: list[dict[str, Any]] = []

    # -- opening ------------------------------------------------------------------------
    @classmethod
    def create(cls, cfg: ExperimentConfig, runs_dir: Path, *, command: str,
               learner: Learner) -> RunFolder:
        """A new ``runs_dir/<name>/<timestamp>-s<seed>``: it appears (renamed from a hidden
        temporary folder) with its config, command, run.json and the learner's episode-0
        files, so a run folder never exists without something to resume from."""
        lock = RunLock(runs_dir, command)
        box: list[dict[str, Any]] = []

        def prepare(folder: Path) -> None:
            lock.run_dir = folder
            lock.acquire()
            box.append(cls._write_new(folder, cfg, command, learner))

        try:
            path = storage.new_run_dir(cfg, runs_dir, prepare)
        except BaseException:
            lock.release()
            raise
        lock.run_dir = path
        return cls(path, cfg, box[0], lock, learner)

    @classmethod
    def create_at(cls, folder: Path, cfg: ExperimentConfig, *, command: str,
                  learner: Learner) -> RunFolder:
        """A new run in ``folder`` (created if missing: a seed of a group, a study cell)."""
        folder = _mkdir(folder)
        lock = RunLock(folder, command).acquire()
        try:
            info = cls._write_new(folder, cfg, command, learner)
        except BaseException:
            lock.release()
            raise
        return cls(folder, cfg, info, lock, learner)

    @classmethod
    def open(cls, folder: Path, *, command: str, trust_pickles: bool = False) -> RunFolder:
        """An existing run, to continue: its learner is loaded and checked
        (``learners.select.open_learner``), rows of ``episodes.csv`` and
        ``evaluations.csv`` past its checkpoint (left by a killed writer) are dropped, and
        ``command`` is added to ``command.txt``."""
        from forcerl_cli.learners.select import open_learner

        folder = Path(folder)
        if not folder.is_dir():
            raise storage.CheckpointError(f"{folder}: no such run folder")
        lock = RunLock(folder, command).acquire()
        try:
            _refuse_links(folder)
            cfg, learner = open_learner(folder, trust_pickles)
            done = learner.episodes_done
            storage.check_episode_rows(folder, done)  # a corrupt file is not appended to
            storage.truncate_episodes(folder, done)
            truncate_evaluations(folder, done)
            info = storage.read_run_json(folder) if (folder / storage.RUN_FILE).exists() \
                else new_info(cfg)
            if (folder / storage.RUN_FILE).exists():
                storage.append_command(folder, command)
        except BaseException:
            lock.release()
            raise
        return cls(folder, cfg, info, lock, learner)

    @staticmethod
    def _write_new(folder: Path, cfg: ExperimentConfig, command: str,
                   learner: Learner) -> dict[str, Any]:
        plan(folder, cfg, command)
        info = new_info(cfg) | learner.save(folder)
        storage.write_run_json(folder, info)
        return info

    def __enter__(self) -> RunFolder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Release the lock (the files stay as last written)."""
        self._lock.release()

    # -- status -------------------------------------------------------------------------
    @property
    def status(self) -> RunStatus:
        return RunStatus.parse(self.info.get("status"))

    def set_status(self, new: RunStatus) -> None:
        """Move to ``new``, or raise ``RunStateError`` if the run's life forbids it."""
        if new not in _ALLOWED[self.status]:
            raise RunStateError(f"{self.path}: a {self.status} run cannot become {new}")
        self.info["status"] = new.value

    def write_info(self, **fields: Any) -> None:
        """Update run.json with ``fields`` (and the time) and write it."""
        self.info.update(fields, updated=storage.now())
        storage.write_run_json(self.path, self.info)

    # -- rows and checkpoints -----------------------------------------------------------
    def add_episodes(self, episodes: dict[str, np.ndarray]) -> None:
        """Episode rows, written to ``episodes.csv`` at the next checkpoint."""
        self._episodes.append(episodes)

    def add_evaluation(self, row: dict[str, Any]) -> None:
        """An ``evaluations.csv`` row, written at the next checkpoint."""
        self._evaluations.append(row)

    def checkpoint(self, learner: Learner, status: RunStatus, **fields: Any) -> None:
        """Append the pending rows, save the learner, then write run.json: a crash leaves
        the previous checkpoint (atomic writes).  A storage failure marks the run failed
        (run.json names the error) and is raised."""
        before = self.status
        try:
            for rows in self._episodes:
                storage.append_episodes(self.path, rows)
            self._episodes.clear()
            append_evaluations(self.path, self._evaluations)
            self._evaluations.clear()
            saved = learner.save(self.path)
            self.set_status(status)
            f1, f2 = learner.filtered
            self.write_info(**saved, episodes_done=learner.episodes_done,
                            env_steps=learner.env_steps, substeps=learner.substeps,
                            filtered=f1, filtered_heavy=f2, **fields)
        except storage.StorageError as exc:
            self.info["status"] = before.value
            self.fail(str(exc))
            raise

    def fail(self, error: str) -> None:
        """Mark the run failed with ``error`` (its last checkpoint stands)."""
        self.set_status(RunStatus.FAILED)
        try:
            self.write_info(error=error)
        except ForcerlError:  # no room for a new file (disk full): in place, then
            with contextlib.suppress(ForcerlError):
                storage.overwrite_run_json(self.path, self.info)
