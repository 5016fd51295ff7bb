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
version intact.  ``qtable.npz`` never holds pickled objects.  Everything read back is
checked (``checks``) before a kernel sees it; an operating-system failure (disk full,
read-only folder, permissions) is one ``StorageError`` line naming the path and the cause.

``resume_config`` is what a resume must not change: the whole resolved experiment except
``RESUME_FREE`` (``name``, ``episodes.count``, since ``resume -n`` adds episodes, and the
``evaluation`` section, which training never reads).  The checkpoint stores it, so an edited
``config.yaml`` is refused with the changed keys named.
"""

from __future__ import annotations

import contextlib
import json
import os
import shlex
import shutil
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

from forcerl_cli import __version__
from forcerl_cli.config import ExperimentConfig, load_experiment
from forcerl_cli.errors import CheckpointError, ConfigError, StorageError
from forcerl_cli.io import checks
from forcerl_cli.rl.learning import AgentState
from forcerl_cli.sim.layouts import EPISODE_COLUMNS, EPISODES

FORMAT_VERSION = 1
_UMASK = os.umask(0)
os.umask(_UMASK)
CONFIG_FILE, RUN_FILE, QTABLE_FILE, EPISODES_FILE, COMMAND_FILE = (
    "config.yaml", "run.json", "qtable.npz", "episodes.csv", "command.txt")


def os_error(path: Path | str, exc: OSError, doing: str = "cannot write") -> StorageError:
    """One line naming the path and the operating system's cause."""
    where = exc.filename if exc.filename is not None else path
    cause = exc.strerror or exc.__class__.__name__
    return StorageError(f"{where}: {doing}: {cause}")


@contextlib.contextmanager
def atomic_open(path: Path, mode: str = "wb") -> Iterator[Any]:
    """Open a temporary file beside ``path``; rename it over ``path`` only on success.

    The temporary name carries this process's PID (``.NAME.pid<PID>.<random>.tmp``), so
    only a provably dead writer's leftovers are ever swept (``lock.sweep_stale_temporaries``).
    """
    path = Path(path)
    if path.is_dir():
        raise StorageError(f"{path}: cannot write: it is a folder; give a file name")
    try:
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.pid{os.getpid()}.",
                                   suffix=".tmp")
    except OSError as exc:
        if not path.parent.is_dir():
            raise StorageError(f"{path}: cannot write: no such folder {path.parent}") from None
        raise _write_error(path, exc) from None
    try:
        os.chmod(tmp, 0o666 & ~_UMASK)
        with os.fdopen(fd, mode) as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException as exc:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        if isinstance(exc, OSError):
            raise _write_error(path, exc) from None
        raise


def _write_error(path: Path, exc: OSError) -> StorageError:
    """``os_error`` naming ``path`` itself, never its temporary file."""
    return StorageError(f"{path}: cannot write: {exc.strerror or exc.__class__.__name__}")


def write_text_atomic(path: Path, text: str) -> None:
    with atomic_open(path, "w") as f:
        f.write(text)


def now() -> str:
    """Local time as written into run files, e.g. 2026-12-12T08:18:36."""
    return time.strftime("%Y-%m-%dT%H:%M:%S")


def new_stamped_dir(base: Path, tag: str = "") -> Path:
    """Create ``base/<YYYYmmdd-HHMMSS><tag>`` (suffixed -2, -3, ... if taken) and return it."""
    base = Path(base)
    check_folder_name(base)
    try:
        base.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise os_error(base, exc, "cannot create the folder") from None
    stamp = time.strftime("%Y%m%d-%H%M%S") + tag
    for i in range(1, 1000):
        d = base / (stamp if i == 1 else f"{stamp}-{i}")
        try:
            d.mkdir()
            return d
        except FileExistsError:
            continue
        except OSError as exc:
            raise os_error(d, exc, "cannot create the folder") from None
    raise CheckpointError(f"{base}: cannot create a new folder for {stamp}")


def new_run_dir(cfg: ExperimentConfig, root: Path = Path("runs"),
                prepare: Callable[[Path], None] | None = None) -> Path:
    """Create ``root/<name>/<timestamp>-s<seed>`` (suffixed -2, -3, ... if taken).

    With ``prepare``, the folder is first filled under a hidden temporary name
    (``prepare(tmp)`` writes config and the episode-0 checkpoint) and then renamed: a run
    folder never exists without a checkpoint to resume from.
    """
    if prepare is None:
        return new_stamped_dir(Path(root) / cfg.name, f"-s{cfg.seed}")
    from forcerl_cli.io.lock import sweep_stale_temporaries

    base = Path(root) / cfg.name
    check_folder_name(base)
    try:
        base.mkdir(parents=True, exist_ok=True)
        sweep_stale_temporaries(base)
        tmp = Path(tempfile.mkdtemp(dir=base, prefix=f".new.pid{os.getpid()}.", suffix=".tmp"))
        os.chmod(tmp, 0o777 & ~_UMASK)
    except OSError as exc:
        raise os_error(base, exc, "cannot create the folder") from None
    try:
        prepare(tmp)
        stamp = time.strftime("%Y%m%d-%H%M%S") + f"-s{cfg.seed}"
        for i in range(1, 1000):
            d = base / (stamp if i == 1 else f"{stamp}-{i}")
            if d.exists():
                continue
            os.rename(tmp, d)
            return d
        raise CheckpointError(f"{base}: cannot create a new folder for {stamp}")
    except BaseException as exc:
        shutil.rmtree(tmp, ignore_errors=True)
        if isinstance(exc, OSError):
            raise os_error(base, exc, "cannot create the run folder") from None
        raise


def check_folder_name(path: Path) -> None:
    """Refuse control characters in a folder path given on the command line."""
    text = str(path)
    if any(ord(c) < 32 or ord(c) == 127 for c in text):
        raise StorageError(f"{text!r}: control characters are not allowed in a path")


def command_line() -> str:
    """This process's command line, for ``command.txt`` (read by the CLI, passed down)."""
    return shlex.join([Path(sys.argv[0]).name, *sys.argv[1:]])


def append_command(run_dir: Path, command: str) -> None:
    """Add ``command`` to ``command.txt``."""
    path = Path(run_dir) / COMMAND_FILE
    try:
        with path.open("a") as f:
            f.write(command + "\n")
    except OSError as exc:
        raise os_error(path, exc) from None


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
        "resume_config": np.array(json.dumps(resume_config(cfg), sort_keys=True)),
    }
    with atomic_open(Path(run_dir) / QTABLE_FILE) as f:
        np.savez(f, **arrays)


RESUME_FREE = ("name", "episodes.count", "evaluation")


def resume_config(cfg: ExperimentConfig) -> dict[str, Any]:
    """The resolved config as dotted keys, without ``RESUME_FREE`` (module docstring)."""
    out: dict[str, Any] = {}
    for section, value in cfg.to_mapping().items():
        if isinstance(value, dict):
            for k, v in value.items():
                out[f"{section}.{k}"] = v
        else:
            out[section] = value
    return {k: v for k, v in out.items()
            if k not in RESUME_FREE and k.split(".")[0] not in RESUME_FREE}


def changed_keys(saved: dict[str, Any], cfg: ExperimentConfig) -> list[str]:
    """Keys whose value in ``cfg`` differs from the checkpoint's ``saved`` mapping."""
    now = resume_config(cfg)
    return sorted(k for k in set(saved) | set(now) if saved.get(k) != now.get(k))


_NPZ_SPEC: checks.Spec = {
    "Q": ("f", None), "visits": ("iu", None), "guide": ("iu", None),
    "episodes_done": ("iu", 0), "filtered": ("f", 0), "filtered_heavy": ("f", 0),
    "substeps": ("iu", 0), "transitions": ("f", 2), "tool_grid_origin": ("f", 1),
    "rng_state": ("U", 0), "format_version": ("iu", 0), "forcerl_version": ("U", 0),
    "config_fingerprint": ("U", 0), "resume_config": ("U", 0),
}


def load_checkpoint(path: Path, cfg: ExperimentConfig) -> AgentState:
    """Read ``qtable.npz`` and check it fits ``cfg``: every member's dtype, shape and range
    (``checks``), the fingerprint and the resolved config it was trained under."""
    from forcerl_cli.io import resources

    path = Path(path)
    resources.check(resources.training_estimate(cfg, 0), f"{path}: loading the Q-table")
    shape = cfg.table_shape
    data = checks.read_npz(path, _NPZ_SPEC, {
        "Q": shape, "visits": shape, "guide": shape[:-1], "transitions": (-1, 5),
        "tool_grid_origin": (2,)})
    need = ("Q", "visits", "guide", "episodes_done", "rng_state", "format_version",
            "config_fingerprint")
    missing = [k for k in need if k not in data]
    if missing:
        raise CheckpointError(f"{path}: not a forcerl Q-table (missing {', '.join(missing)})")
    if int(data["format_version"]) != FORMAT_VERSION:
        raise CheckpointError(f"{path}: format_version = {int(data['format_version'])}, this "
                              f"forcerl reads {FORMAT_VERSION}")
    episodes_done = checks.scalar_int(path, data, "episodes_done")
    substeps = checks.scalar_int(path, data, "substeps") if "substeps" in data else 0
    changed: list[str] = []
    if "resume_config" in data:
        saved = checks.parse_json(path, str(data["resume_config"]))
        if not isinstance(saved, dict):
            raise CheckpointError(f"{path}: resume_config is not a mapping")
        changed = changed_keys(saved, cfg)
    shown = ", ".join(changed[:8]) + (" ..." if len(changed) > 8 else "")
    found, want = str(data["config_fingerprint"]), cfg.fingerprint()
    if found != want:
        raise CheckpointError(f"{path}: config fingerprint {found} does not match the run's "
                              f"config.yaml ({want}); the Q-table was trained on other physics "
                              "or bins" + (f" (changed: {shown})" if changed else ""))
    if cfg.learning.state == "tool_position" and "tool_grid_origin" in data:
        found_o, want_o = tuple(data["tool_grid_origin"].tolist()), cfg.tool_grid_origin
        if found_o != want_o:
            raise CheckpointError(f"{path}: tool grid origin {found_o} does not match the one "
                                  f"the run's seed gives ({want_o}); was the seed changed?")
    if changed:
        raise CheckpointError(
            f"{path.parent / CONFIG_FILE}: edited since the checkpoint was written "
            f"(changed: {shown}); a run continues only under the config it was trained "
            "with (train a new run for other values)")
    rng = np.random.Generator(np.random.PCG64())
    try:
        state = checks.parse_json(path, str(data["rng_state"]))
        if not isinstance(state, dict) or state.get("bit_generator") != "PCG64":
            raise ValueError("not a PCG64 state")
        rng.bit_generator.state = state
    except (ValueError, TypeError, KeyError, OverflowError, CheckpointError) as exc:
        raise CheckpointError(f"{path}: corrupt random-generator state ({exc})") from None
    n_s, n_a = cfg.n_states, cfg.control.n_actions
    agent = AgentState(
        Q=np.ascontiguousarray(data["Q"].reshape(n_s, -1), dtype=np.float64),
        visits=np.ascontiguousarray(data["visits"].reshape(n_s, -1), dtype=np.int64),
        guide=np.ascontiguousarray(data["guide"].reshape(n_s), dtype=np.int64),
        rng=rng,
        episodes_done=episodes_done,
        filtered=checks.scalar_float(path, data, "filtered"),
        filtered_heavy=checks.scalar_float(path, data, "filtered_heavy"),
        substeps=substeps,
        transitions=np.ascontiguousarray(data.get("transitions", np.zeros((0, 5))),
                                         dtype=np.float64).reshape(-1, 5),
    )
    if data["visits"].dtype.kind == "u" and data["visits"].size and \
            data["visits"].max() > np.iinfo(np.int64).max:
        raise CheckpointError(f"{path}: visits holds counts beyond int64")
    checks.check_agent(path, agent.Q, agent.visits, agent.guide, agent.transitions, n_s, n_a)
    return agent


# -- metadata and metrics -------------------------------------------------------------------
def write_run_json(run_dir: Path, info: dict[str, Any]) -> None:
    write_text_atomic(Path(run_dir) / RUN_FILE, json.dumps(info, indent=2) + "\n")


def read_run_json(run_dir: Path) -> dict[str, Any]:
    path = Path(run_dir) / RUN_FILE
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise CheckpointError(f"{run_dir}: not a forcerl run folder (no {RUN_FILE})") from None
    except OSError as exc:
        raise os_error(path, exc, "cannot read") from None
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError:
        raise CheckpointError(f"{path}: corrupt run file (not UTF-8)") from None
    return checks.check_run_info(path, checks.parse_json(path, text))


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
        first = exc.problems[0].removeprefix(f"{run_dir / CONFIG_FILE}: ")
        raise CheckpointError(f"{run_dir / CONFIG_FILE}: invalid: {first}") from None
    agent = load_checkpoint(run_dir / QTABLE_FILE, cfg)
    rows = count_episode_rows(run_dir)
    if rows < agent.episodes_done:
        raise CheckpointError(f"{run_dir / EPISODES_FILE}: {rows} episode rows, but the "
                              f"checkpoint has episodes_done = {agent.episodes_done}")
    return cfg, agent, info


def load_run_or_new(run_dir: Path) -> tuple[ExperimentConfig, AgentState]:
    """``load_run``'s config and agent; a folder whose writer was killed before its first
    checkpoint (``config.yaml`` only) starts again from episode 0 (nothing was trained)."""
    run_dir = Path(run_dir)
    nothing = not (run_dir / RUN_FILE).exists() and not (run_dir / QTABLE_FILE).exists()
    if nothing and (run_dir / CONFIG_FILE).is_file() and \
            count_episode_rows(run_dir) == 0:
        try:
            cfg = load_experiment(run_dir / CONFIG_FILE)
        except ConfigError as exc:
            first = exc.problems[0].removeprefix(f"{run_dir / CONFIG_FILE}: ")
            raise CheckpointError(f"{run_dir / CONFIG_FILE}: invalid: {first}") from None
        return cfg, AgentState.new(cfg)
    cfg, agent, _ = load_run(run_dir)
    return cfg, agent


def append_episodes(run_dir: Path, episodes: dict[str, np.ndarray]) -> None:
    """Append episode rows to ``episodes.csv`` (header written on creation).  A failed
    append (disk full) is cut back to where it began, so no half row is left."""
    path = Path(run_dir) / EPISODES_FILE
    new = not path.exists()
    cols = [episodes[c] for c in EPISODE_COLUMNS]
    text = [EPISODES.csv_header + "\n"] if new else []
    for row in zip(*cols, strict=True):
        text.append(EPISODES.csv_line(row) + "\n")
    try:
        with path.open("a") as f:
            start = f.tell()
            try:
                f.write("".join(text))
                f.flush()
            except OSError:
                with contextlib.suppress(OSError):
                    f.truncate(start)
                raise
    except OSError as exc:
        raise os_error(path, exc) from None


def count_episode_rows(run_dir: Path) -> int:
    """Rows of ``episodes.csv`` after its header (0 without the file)."""
    path = Path(run_dir) / EPISODES_FILE
    try:
        with path.open("rb") as f:
            n = sum(chunk.count(b"\n") for chunk in iter(lambda: f.read(1 << 20), b""))
    except FileNotFoundError:
        return 0
    except OSError as exc:
        raise os_error(path, exc, "cannot read") from None
    return max(n - 1, 0)


def truncate_episodes(run_dir: Path, episodes_done: int) -> None:
    """Drop rows past ``episodes_done`` (left by a run killed before its checkpoint)."""
    path = Path(run_dir) / EPISODES_FILE
    if not path.exists():
        return
    try:
        lines = path.read_bytes().decode("ascii", "replace").splitlines(keepends=True)
    except OSError as exc:
        raise os_error(path, exc, "cannot read") from None
    if len(lines) - 1 > episodes_done:
        write_text_atomic(path, "".join(lines[: episodes_done + 1]))


def read_episodes(run_dir: Path, episodes_done: int | None = None) -> dict[str, np.ndarray]:
    """``episodes.csv`` as columns, checked (``checks.check_episodes``); with
    ``episodes_done``, the first that many rows (a consistent snapshot of a training run:
    rows past the last checkpoint are not part of it)."""
    path = Path(run_dir) / EPISODES_FILE
    if not path.exists():
        return {c: np.zeros(0) for c in EPISODE_COLUMNS}
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise os_error(path, exc, "cannot read") from None
    try:
        lines = raw.decode("ascii").splitlines()
    except UnicodeDecodeError:
        raise CheckpointError(f"{path}: not a forcerl episodes file (not ASCII)") from None
    if not lines:
        return {c: np.zeros(0) for c in EPISODE_COLUMNS}
    body = lines[1:] if episodes_done is None else lines[1:episodes_done + 1]
    try:
        data = np.array([[float(v) for v in line.split(",")] for line in body],
                        dtype=np.float64).reshape(len(body), -1)
    except ValueError as exc:
        raise CheckpointError(f"{path}: malformed row ({str(exc)[:80]})") from None
    if not len(body):
        data = np.zeros((0, len(EPISODE_COLUMNS)))
    checks.check_episodes(path, lines[0], data, EPISODE_COLUMNS)
    return {c: data[:, i] for i, c in enumerate(EPISODE_COLUMNS)}
