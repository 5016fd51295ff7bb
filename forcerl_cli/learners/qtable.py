"""``qtable.npz``: the tabular learner's checkpoint, and the checked load of a table run.

Q, visits, guide, episodes done, RNG state, format, fingerprint and the replay store of
transitions (empty without replay), written atomically (``io.storage.atomic_open``) and
never as pickled objects.  Everything read back is checked (``io.checks``) before a kernel
sees it.

``resume_config`` is what a resume must not change: the whole resolved experiment except
``RESUME_FREE`` (``name``, ``episodes.count``, since ``resume -n`` adds episodes, and the
``evaluation`` section, which training never reads).  The checkpoint stores it, so an edited
``config.yaml`` is refused with the changed keys named.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from forcerl_cli import __version__
from forcerl_cli.config import ExperimentConfig, load_experiment
from forcerl_cli.errors import CheckpointError, ConfigError
from forcerl_cli.io import checks
from forcerl_cli.io.storage import (
    CONFIG_FILE,
    EPISODES_FILE,
    QTABLE_FILE,
    RUN_FILE,
    atomic_open,
    count_episode_rows,
    read_run_json,
)
from forcerl_cli.rl.learning import AgentState

FORMAT_VERSION = 1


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


def changed_keys(saved: dict[str, Any], cfg: Any) -> list[str]:
    """Keys whose value in ``cfg`` (an experiment of either kind) differs from the
    checkpoint's ``saved`` mapping (parsed from JSON, so ``cfg``'s values are compared as
    JSON gives them back: a tuple as a list).

    A key the checkpoint does not hold came with a later forcerl; at its default it means
    what the run was trained under (every new key's default keeps the old behaviour), so
    it is no change."""
    now = json.loads(json.dumps(resume_config(cfg)))
    default = json.loads(json.dumps(resume_config(type(cfg)())))
    return sorted(k for k in set(saved) | set(now) if saved.get(k) != now.get(k)
                  and not (k not in saved and k in default and now.get(k) == default[k]))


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
    _check_format(path, data)
    _check_trained_under(path, data, cfg)
    n_s, n_a = cfg.n_states, cfg.control.n_actions
    agent = AgentState(
        Q=np.ascontiguousarray(data["Q"].reshape(n_s, -1), dtype=np.float64),
        visits=np.ascontiguousarray(data["visits"].reshape(n_s, -1), dtype=np.int64),
        guide=np.ascontiguousarray(data["guide"].reshape(n_s), dtype=np.int64),
        rng=saved_generator(path, data),
        episodes_done=checks.scalar_int(path, data, "episodes_done"),
        filtered=checks.scalar_float(path, data, "filtered"),
        filtered_heavy=checks.scalar_float(path, data, "filtered_heavy"),
        substeps=checks.scalar_int(path, data, "substeps") if "substeps" in data else 0,
        transitions=np.ascontiguousarray(data.get("transitions", np.zeros((0, 5))),
                                         dtype=np.float64).reshape(-1, 5),
    )
    if data["visits"].dtype.kind == "u" and data["visits"].size and \
            data["visits"].max() > np.iinfo(np.int64).max:
        raise CheckpointError(f"{path}: visits holds counts beyond int64")
    checks.check_agent(path, agent.Q, agent.visits, agent.guide, agent.transitions, n_s, n_a)
    return agent


def _check_format(path: Path, data: dict[str, np.ndarray]) -> None:
    """Every member a Q-table has, in this forcerl's format."""
    need = ("Q", "visits", "guide", "episodes_done", "rng_state", "format_version",
            "config_fingerprint")
    missing = [k for k in need if k not in data]
    if missing:
        raise CheckpointError(f"{path}: not a forcerl Q-table (missing {', '.join(missing)})")
    if int(data["format_version"]) != FORMAT_VERSION:
        raise CheckpointError(f"{path}: format_version = {int(data['format_version'])}, this "
                              f"forcerl reads {FORMAT_VERSION}")


def _check_trained_under(path: Path, data: dict[str, np.ndarray], cfg: ExperimentConfig
                         ) -> None:
    """The table was trained under ``cfg``: fingerprint, tool grid and resolved config."""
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


def saved_generator(path: Path, data: dict[str, np.ndarray]) -> np.random.Generator:
    """The run's random generator, continued from its saved PCG64 state."""
    rng = np.random.Generator(np.random.PCG64())
    try:
        state = checks.parse_json(path, str(data["rng_state"]))
        if not isinstance(state, dict) or state.get("bit_generator") != "PCG64":
            raise ValueError("not a PCG64 state")
        rng.bit_generator.state = state
    except (ValueError, TypeError, KeyError, OverflowError, CheckpointError) as exc:
        raise CheckpointError(f"{path}: corrupt random-generator state ({exc})") from None
    return rng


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


def _untrained(run_dir: Path) -> bool:
    """No episode trained: no rows, and no run.json or one at episode 0."""
    if not (run_dir / CONFIG_FILE).is_file() or count_episode_rows(run_dir):
        return False
    return not (run_dir / RUN_FILE).exists() or \
        read_run_json(run_dir).get("episodes_done", 0) == 0


def load_run_or_new(run_dir: Path) -> tuple[ExperimentConfig, AgentState]:
    """``load_run``'s config and agent; a folder with nothing trained (its config, and a
    run.json at episode 0 at most: a planned seed, or a writer killed before its first
    checkpoint) starts again from episode 0."""
    run_dir = Path(run_dir)
    if not (run_dir / QTABLE_FILE).exists() and _untrained(run_dir):
        try:
            cfg = load_experiment(run_dir / CONFIG_FILE)
        except ConfigError as exc:
            first = exc.problems[0].removeprefix(f"{run_dir / CONFIG_FILE}: ")
            raise CheckpointError(f"{run_dir / CONFIG_FILE}: invalid: {first}") from None
        return cfg, AgentState.new(cfg)
    cfg, agent, _ = load_run(run_dir)
    return cfg, agent
