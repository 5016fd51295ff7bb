"""Run folders: layout, atomic writes, the Q-table checkpoint and the metrics CSV.

Layout of ``runs/<experiment>/<YYYYmmdd-HHMMSS>-s<seed>/``:

===============  ===========================================================
config.yaml      the resolved experiment (every key, defaults filled in)
command.txt      the command lines that produced and extended the run
run.json         version, seed, episodes done, status, train seconds, substeps
qtable.npz       Q, visits, guide, episodes done, RNG state, format, fingerprint,
                 and the replay store of transitions (empty without replay)
episodes.csv     one row per training episode (``layouts.EPISODES``)
===============  ===========================================================

Every file is written to a temporary name and renamed, so a crash leaves the previous
version intact.  ``qtable.npz`` never holds pickled objects.
"""

from __future__ import annotations

import contextlib
import json
import os
import shlex
import sys
import tempfile
import time
import zipfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from forcerl_cli import __version__
from forcerl_cli.config import ExperimentConfig, load_experiment
from forcerl_cli.errors import CheckpointError, ConfigError
from forcerl_cli.layouts import EPISODE_COLUMNS, EPISODES
from forcerl_cli.rl.learning import AgentState

FORMAT_VERSION = 1
_UMASK = os.umask(0)
os.umask(_UMASK)
CONFIG_FILE, RUN_FILE, QTABLE_FILE, EPISODES_FILE, COMMAND_FILE = (
    "config.yaml", "run.json", "qtable.npz", "episodes.csv", "command.txt")


@contextlib.contextmanager
def atomic_open(path: Path, mode: str = "wb") -> Iterator[Any]:
    """Open a temporary file beside ``path``; rename it over ``path`` only on success."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.chmod(tmp, 0o666 & ~_UMASK)
    try:
        with os.fdopen(fd, mode) as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def write_text_atomic(path: Path, text: str) -> None:
    with atomic_open(path, "w") as f:
        f.write(text)


def now() -> str:
    """Local time as written into run files, e.g. 2026-12-12T08:18:36."""
    return time.strftime("%Y-%m-%dT%H:%M:%S")


def new_stamped_dir(base: Path, tag: str = "") -> Path:
    """Create ``base/<YYYYmmdd-HHMMSS><tag>`` (suffixed -2, -3, ... if taken) and return it."""
    base = Path(base)
    base.mkdir(parents=True, exist_ok=True)
    stamp = time.strftime("%Y%m%d-%H%M%S") + tag
    for i in range(1, 1000):
        d = base / (stamp if i == 1 else f"{stamp}-{i}")
        try:
            d.mkdir()
            return d
        except FileExistsError:
            continue
    raise CheckpointError(f"{base}: cannot create a new folder for {stamp}")


def new_run_dir(cfg: ExperimentConfig, root: Path = Path("runs")) -> Path:
    """Create ``root/<name>/<timestamp>-s<seed>`` (suffixed -2, -3, ... if taken)."""
    return new_stamped_dir(Path(root) / cfg.name, f"-s{cfg.seed}")


def command_line() -> str:
    return shlex.join([Path(sys.argv[0]).name, *sys.argv[1:]])


# -- Q-table ------------------------------------------------------------------------------
def save_checkpoint(run_dir: Path, cfg: ExperimentConfig, agent: AgentState) -> None:
    """Write ``qtable.npz`` atomically (no pickle)."""
    shape = cfg.table_shape
    arrays = {
        "Q": agent.Q.reshape(shape),
        "visits": agent.visits.reshape(shape),
        "guide": agent.guide.reshape(shape[:-1]),
        "episodes_done": np.int64(agent.episodes_done),
        "filtered": np.float64(agent.filtered),
        "filtered_heavy": np.float64(agent.filtered_heavy),
        "substeps": np.int64(agent.substeps),
        "transitions": agent.transitions,
        "tool_grid_origin": np.array(cfg.tool_grid_origin),
        "rng_state": np.array(json.dumps(agent.rng.bit_generator.state)),
        "format_version": np.int64(FORMAT_VERSION),
        "forcerl_version": np.array(__version__),
        "config_fingerprint": np.array(cfg.fingerprint()),
    }
    with atomic_open(Path(run_dir) / QTABLE_FILE) as f:
        np.savez(f, **arrays)


def load_checkpoint(path: Path, cfg: ExperimentConfig) -> AgentState:
    """Read ``qtable.npz`` and check it fits ``cfg`` (shape and fingerprint)."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
    except FileNotFoundError:
        raise CheckpointError(f"{path}: no Q-table in this run folder") from None
    except (zipfile.BadZipFile, ValueError, OSError, EOFError) as exc:
        raise CheckpointError(f"{path}: corrupt or truncated Q-table file ({exc})") from None
    need = ("Q", "visits", "guide", "episodes_done", "rng_state", "format_version",
            "config_fingerprint")
    missing = [k for k in need if k not in data]
    if missing:
        raise CheckpointError(f"{path}: not a forcerl Q-table (missing {', '.join(missing)})")
    if int(data["format_version"]) != FORMAT_VERSION:
        raise CheckpointError(f"{path}: format_version = {int(data['format_version'])}, this "
                              f"forcerl reads {FORMAT_VERSION}")
    if data["Q"].shape != cfg.table_shape:
        raise CheckpointError(f"{path}: Q-table shape {data['Q'].shape} does not fit the run's "
                              f"config, which needs {cfg.table_shape}")
    found, want = str(data["config_fingerprint"]), cfg.fingerprint()
    if found != want:
        raise CheckpointError(f"{path}: config fingerprint {found} does not match the run's "
                              f"config.yaml ({want}); the Q-table was trained on other physics "
                              "or bins")
    if cfg.learning.state == "tool_position" and "tool_grid_origin" in data:
        found_o, want_o = tuple(data["tool_grid_origin"].tolist()), cfg.tool_grid_origin
        if found_o != want_o:
            raise CheckpointError(f"{path}: tool grid origin {found_o} does not match the one "
                                  f"the run's seed gives ({want_o}); was the seed changed?")
    rng = np.random.Generator(np.random.PCG64())
    try:
        rng.bit_generator.state = json.loads(str(data["rng_state"]))
    except (ValueError, TypeError, KeyError) as exc:
        raise CheckpointError(f"{path}: corrupt random-generator state ({exc})") from None
    n_s = cfg.n_states
    return AgentState(
        Q=np.ascontiguousarray(data["Q"].reshape(n_s, -1), dtype=np.float64),
        visits=np.ascontiguousarray(data["visits"].reshape(n_s, -1), dtype=np.int64),
        guide=np.ascontiguousarray(data["guide"].reshape(n_s), dtype=np.int64),
        rng=rng,
        episodes_done=int(data["episodes_done"]),
        filtered=float(data.get("filtered", 0.0)),
        filtered_heavy=float(data.get("filtered_heavy", 0.0)),
        substeps=int(data.get("substeps", 0)),
        transitions=np.ascontiguousarray(data.get("transitions", np.zeros((0, 5))),
                                         dtype=np.float64).reshape(-1, 5),
    )


# -- metadata and metrics -------------------------------------------------------------------
def write_run_json(run_dir: Path, info: dict[str, Any]) -> None:
    write_text_atomic(Path(run_dir) / RUN_FILE, json.dumps(info, indent=2) + "\n")


def read_run_json(run_dir: Path) -> dict[str, Any]:
    path = Path(run_dir) / RUN_FILE
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise CheckpointError(f"{run_dir}: not a forcerl run folder (no {RUN_FILE})") from None
    except json.JSONDecodeError as exc:
        raise CheckpointError(f"{path}: corrupt run file ({exc})") from None


def load_run(run_dir: Path) -> tuple[ExperimentConfig, AgentState, dict[str, Any]]:
    """The resolved config, the agent state and run.json of a run folder."""
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise CheckpointError(f"{run_dir}: no such run folder")
    info = read_run_json(run_dir)
    if not (run_dir / CONFIG_FILE).exists():
        raise CheckpointError(f"{run_dir}: not a forcerl run folder (no {CONFIG_FILE})")
    try:
        cfg = load_experiment(run_dir / CONFIG_FILE)
    except ConfigError as exc:
        raise CheckpointError(f"{run_dir / CONFIG_FILE}: invalid: {exc.problems[0]}") from None
    return cfg, load_checkpoint(run_dir / QTABLE_FILE, cfg), info


def append_episodes(run_dir: Path, episodes: dict[str, np.ndarray]) -> None:
    """Append episode rows to ``episodes.csv`` (header written on creation)."""
    path = Path(run_dir) / EPISODES_FILE
    new = not path.exists()
    cols = [episodes[c] for c in EPISODE_COLUMNS]
    with path.open("a") as f:
        if new:
            f.write(EPISODES.csv_header + "\n")
        for row in zip(*cols, strict=True):
            f.write(EPISODES.csv_line(row) + "\n")


def truncate_episodes(run_dir: Path, episodes_done: int) -> None:
    """Drop rows past ``episodes_done`` (left by a run killed before its checkpoint)."""
    path = Path(run_dir) / EPISODES_FILE
    if not path.exists():
        return
    lines = path.read_text().splitlines(keepends=True)
    if len(lines) - 1 > episodes_done:
        write_text_atomic(path, "".join(lines[: episodes_done + 1]))


def read_episodes(run_dir: Path) -> dict[str, np.ndarray]:
    """``episodes.csv`` as columns."""
    path = Path(run_dir) / EPISODES_FILE
    if not path.exists():
        return {c: np.zeros(0) for c in EPISODE_COLUMNS}
    data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    return {c: data[:, i] for i, c in enumerate(EPISODE_COLUMNS)}
