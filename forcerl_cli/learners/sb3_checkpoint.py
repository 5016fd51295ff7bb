"""``sb3_checkpoint.npz``: an SB3 learner's checkpoint as plain arrays, no pickle.

One ``.npz`` (numpy's zip of ``.npy`` arrays; read back member by member, headers checked
before any data is read, never with ``allow_pickle``) holds everything a run continues
from, so it is opened without running any code from the file:

===============================  ==========================================================
``policy/<name>``                every tensor of ``model.policy.state_dict()`` (the networks:
                                 DQN's target network; SAC's and TD3's ``actor``,
                                 ``critic``, ``critic_target``, TD3's ``actor_target``)
``optimizer/<i>/<key>``          the policy's optimizer's state of parameter ``i`` (DQN,
                                 PPO, A2C: Adam's ``step``, ``exp_avg``, ``exp_avg_sq``;
                                 RMSprop's ``square_avg``)
``optimizer_actor/<i>/<key>``,   SAC's and TD3's two optimizers (Adam), the same keys
``optimizer_critic/<i>/<key>``
``optimizer_ent_coef/0/<key>``,  SAC's learned entropy coefficient (``ent_coef: auto``): its
``extra/log_ent_coef``           optimizer's state and the log of the coefficient
``buffer/<field>``               an off-policy agent's replay buffer (DQN, SAC, TD3):
                                 ``observations``, ``next_observations``, ``actions`` (DQN:
                                 the index; SAC, TD3: the Box action scaled to [-1, 1],
                                 float32), ``rewards``, ``dones``, ``timeouts``, the filled
                                 rows only (all of them once it is full)
``rng/torch``                    ``torch.get_rng_state()`` (uint8)
``rng/numpy``, ``rng/python``    the global numpy (MT19937 key) and Python generators
                                 (SB3 draws DQN's exploration and the batches from numpy's;
                                 SAC's and TD3's warm-up actions from the action space's)
``ep_info``                      SB3's last episode returns and lengths (its logger's means)
``meta``                         JSON: ``format_version``, ``algorithm``, the fingerprint,
                                 ``episodes_done``, ``filtered``, ``filtered_heavy``,
                                 ``num_timesteps``, ``n_updates``, ``episode_num``,
                                 ``n_calls``, ``exploration_rate``, ``progress_remaining``,
                                 the buffer's ``pos`` and ``full``, the action space's and
                                 each env's PCG64 state
``resume_config``                JSON: the resolved config a resume must not change
                                 (``qtable.resume_config``)
===============================  ==========================================================

Nothing else is stored: the algorithm, its hyperparameters, the spaces and the optimizer's
settings are rebuilt from the run's validated ``config.yaml`` (``sb3.new_model``), and the
arrays are loaded into that fresh model.  Every array read back is checked against the
model built from the config: its name, dtype and shape, finite values, actions and
discrete observations in range, flags 0 or 1 (``load_into``).  ``model_arrays`` and
``load_into`` know nothing of forcerl's config (they are tested on Gymnasium's
``Pendulum-v1``); ``save`` and ``read_meta`` add and check what ties a file to its run.

The file is **self-describing**: it holds its own ``episodes_done`` and ``num_timesteps``,
so a run is continued from the file, whatever run.json says.  The run folder writes the
episode rows first, then this file (one atomic rename), then run.json
(``runs.folder.RunFolder.checkpoint``): a ``kill -9`` between any two leaves either the old
file (rows past it are dropped on resume) or the new one with run.json one checkpoint
behind (the next session rewrites it); neither is refused.
"""

from __future__ import annotations

import json
import math
import random
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from forcerl_cli import __version__
from forcerl_cli.config import ExperimentConfig
from forcerl_cli.errors import CheckpointError
from forcerl_cli.io import checks
from forcerl_cli.io.storage import CONFIG_FILE, atomic_open
from forcerl_cli.learners.qtable import changed_keys, resume_config

CHECKPOINT_FILE = "sb3_checkpoint.npz"
FORMAT_VERSION = 1
_OPTIMIZERS = ("optimizer", "optimizer_actor", "optimizer_critic", "optimizer_ent_coef")
"""the member prefix of each optimizer an SB3 agent may have (``_optimizers``)"""
_EXTRA = ("log_ent_coef",)
"""tensors of the algorithm outside the policy's state_dict (SAC's ``log_ent_coef``)"""
_SCALED_BOUND = 1.0 + 1e-6
"""a Box action in the replay buffer is scaled to [-1, 1] (float32 rounding allowed)"""
_OPTIMIZER_KEYS = ("step", "exp_avg", "exp_avg_sq", "max_exp_avg_sq", "square_avg",
                   "momentum_buffer", "grad_avg")
"""the per-parameter state of torch's Adam and RMSprop (SB3's optimizers)"""
_BUFFER_FIELDS = ("observations", "next_observations", "actions", "rewards", "dones",
                  "timeouts")
_META_INTS = ("episodes_done", "num_timesteps", "n_updates", "episode_num")
_META_FLOATS = ("filtered", "filtered_heavy", "progress_remaining")


# -- writing --------------------------------------------------------------------------------
def save(path: Path, model: Any, cfg: ExperimentConfig, *, episodes_done: int,
         filtered: tuple[float, float]) -> None:
    """Write the checkpoint of ``model`` atomically (temporary file, fsync, rename)."""
    arrays, meta = model_arrays(model)
    meta = {"format_version": FORMAT_VERSION, "forcerl_version": __version__,
            "algorithm": cfg.learning.algorithm, "config_fingerprint": cfg.fingerprint(),
            "episodes_done": int(episodes_done), "filtered": float(filtered[0]),
            "filtered_heavy": float(filtered[1])} | meta
    arrays["meta"] = np.array(json.dumps(meta))
    arrays["resume_config"] = np.array(json.dumps(resume_config(cfg), sort_keys=True))
    with atomic_open(Path(path)) as f:
        np.savez(f, **arrays)


def _optimizers(model: Any) -> dict[str, Any]:
    """The agent's optimizers by member prefix (``_OPTIMIZERS``): the policy's (DQN, PPO,
    A2C), the actor's and the critic's (SAC, TD3), SAC's entropy coefficient's."""
    out = {"optimizer": getattr(model.policy, "optimizer", None),
           "optimizer_actor": getattr(getattr(model.policy, "actor", None), "optimizer", None),
           "optimizer_critic": getattr(getattr(model.policy, "critic", None), "optimizer",
                                       None),
           "optimizer_ent_coef": getattr(model, "ent_coef_optimizer", None)}
    return {k: v for k, v in out.items() if v is not None}


def _extras(model: Any) -> dict[str, Any]:
    """The agent's tensors outside its policy (``_EXTRA``) that it has."""
    import torch

    return {k: t for k in _EXTRA if torch.is_tensor(t := getattr(model, k, None))}


def model_arrays(model: Any) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """Everything ``model`` continues from as arrays (the members of the module docstring
    but ``meta`` and ``resume_config``) and its scalars (``meta``'s counters, buffer
    position and generator states), whatever env it trains on."""
    import torch

    arrays: dict[str, np.ndarray] = {}
    for name, t in model.policy.state_dict().items():
        arrays[f"policy/{name}"] = t.detach().cpu().numpy()
    for prefix, opt in _optimizers(model).items():
        for i, state in opt.state_dict()["state"].items():
            for key, value in state.items():
                arrays[f"{prefix}/{int(i)}/{key}"] = np.asarray(
                    value.detach().cpu().numpy() if torch.is_tensor(value) else value)
    for name, t in _extras(model).items():
        arrays[f"extra/{name}"] = t.detach().cpu().numpy().copy()
    buffer = getattr(model, "replay_buffer", None)
    pos = full = None
    if buffer is not None:
        pos, full = int(buffer.pos), bool(buffer.full)
        rows = buffer.buffer_size if full else pos
        for name in _BUFFER_FIELDS:
            data = getattr(buffer, name, None)
            if data is not None:  # next_observations is None with optimize_memory_usage
                arrays[f"buffer/{name}"] = data[:rows]
    np_state = np.random.get_state(legacy=False)
    py_state = random.getstate()
    arrays["rng/torch"] = torch.get_rng_state().numpy()
    arrays["rng/numpy"] = np.asarray(np_state["state"]["key"], dtype=np.uint32)
    arrays["rng/python"] = np.asarray(py_state[1], dtype=np.uint32)
    ep_info = list(model.ep_info_buffer or [])
    arrays["ep_info"] = np.array([[float(e["r"]), float(e["l"]), float(e["t"])]
                                  for e in ep_info], dtype=np.float64).reshape(-1, 3)
    env = model.get_env()
    meta = {
        "num_timesteps": int(model.num_timesteps),
        "n_updates": int(model._n_updates), "episode_num": int(model._episode_num),
        "n_calls": _opt_int(getattr(model, "_n_calls", None)),
        "exploration_rate": _opt_float(getattr(model, "exploration_rate", None)),
        "progress_remaining": float(model._current_progress_remaining),
        "buffer_pos": pos, "buffer_full": full,
        "numpy_rng": {"pos": int(np_state["state"]["pos"]),
                      "has_gauss": int(np_state["has_gauss"]),
                      "gauss": float(np_state["gauss"])},
        "python_gauss_next": py_state[2],
        "action_space_rng": model.action_space.np_random.bit_generator.state,
        "env_rngs": [g.bit_generator.state for g in env.get_attr("np_random")]
        if env is not None else None,
    }
    return arrays, meta


def _opt_int(v: Any) -> int | None:
    return None if v is None else int(v)


def _opt_float(v: Any) -> float | None:
    return None if v is None else float(v)


# -- reading --------------------------------------------------------------------------------
def read_meta(path: Path, cfg: ExperimentConfig) -> dict[str, Any]:
    """The checkpoint's scalars (``meta``), checked: its format, the algorithm and config
    it was trained under, counters >= 0, finite numbers."""
    path = Path(path)
    data = checks.read_npz(path, {"meta": ("U", 0), "resume_config": ("U", 0)}, {},
                           what="SB3 checkpoint")
    if "meta" not in data or "resume_config" not in data:
        raise CheckpointError(f"{path}: not a forcerl SB3 checkpoint (no meta)")
    meta = checks.parse_json(path, str(data["meta"]))
    if not isinstance(meta, dict):
        raise CheckpointError(f"{path}: meta is not a mapping")
    if meta.get("format_version") != FORMAT_VERSION:
        raise CheckpointError(f"{path}: format_version = {meta.get('format_version')!r}, "
                              f"this forcerl reads {FORMAT_VERSION}")
    if meta.get("algorithm") != cfg.learning.algorithm:
        raise CheckpointError(f"{path}: holds a {meta.get('algorithm')!r} agent, the run's "
                              f"config.yaml trains {cfg.learning.algorithm!r}")
    saved = checks.parse_json(path, str(data["resume_config"]))
    if not isinstance(saved, dict):
        raise CheckpointError(f"{path}: resume_config is not a mapping")
    changed = changed_keys(_with_implicit_defaults(saved, cfg), cfg)
    if changed or meta.get("config_fingerprint") != cfg.fingerprint():
        shown = ", ".join(changed[:8]) + (" ..." if len(changed) > 8 else "")
        raise CheckpointError(
            f"{path.parent / CONFIG_FILE}: edited since the checkpoint was written"
            + (f" (changed: {shown})" if changed else " (its fingerprint differs)")
            + "; a run continues only under the config it was trained with (train a new "
            "run for other values)")
    for key in _META_INTS:
        _need(path, meta, key, lambda v: isinstance(v, int) and not isinstance(v, bool)
              and 0 <= v < 2**62, "an integer >= 0")
    for key in _META_FLOATS:
        _need(path, meta, key, lambda v: isinstance(v, int | float)
              and not isinstance(v, bool) and math.isfinite(v), "a finite number")
    for key in ("n_calls", "exploration_rate", "buffer_pos", "buffer_full",
                "python_gauss_next", "env_rngs"):
        meta.setdefault(key, None)
    return meta


def _with_implicit_defaults(saved: dict[str, Any], cfg: ExperimentConfig) -> dict[str, Any]:
    """``saved`` with the SB3 defaults a spatial run's config.yaml left implicit when it was
    written (before ``sb3_params.constructor_defaults`` wrote them out): those it trained
    with, so the same values now are no edit."""
    from forcerl_cli.config import is_spatial
    from forcerl_cli.sb3_params import constructor_defaults

    if not is_spatial(cfg) or any(k.startswith("sb3.") for k in saved):
        return saved
    return {f"sb3.{k}": v for k, v in constructor_defaults(cfg.learning.algorithm).items()
            } | saved


def _need(path: Path, meta: dict[str, Any], key: str, ok: Any, what: str) -> None:
    if key not in meta or not ok(meta[key]):
        raise CheckpointError(f"{path}: meta {key} = {meta.get(key)!r}: expected {what}")


def load_into(path: Path, model: Any, meta: dict[str, Any], *, training: bool) -> None:
    """Load the arrays of a checked checkpoint into ``model``, a fresh model built from the
    run's config; ``meta``: its checked scalars (``read_meta``).  ``training``: the
    optimizers, the replay buffer, the counters and the random generators too (a resume);
    else the policy alone (an evaluation)."""
    import torch

    path = Path(path)
    names = _member_names(path)
    policy = model.policy.state_dict()
    want: dict[str, tuple[np.dtype, tuple[int, ...]]] = {
        f"policy/{k}": (_np_dtype(t), tuple(t.shape)) for k, t in policy.items()}
    _no_strangers(path, names, "policy/", want)
    buffer = getattr(model, "replay_buffer", None) if training else None
    if training:
        for prefix, opt in _optimizers(model).items():
            want |= _optimizer_members(path, names, prefix, opt)
        extras = _extras(model)
        want |= {f"extra/{k}": (_np_dtype(t), tuple(t.shape)) for k, t in extras.items()}
        _no_strangers(path, names, "extra/", want)
        stray = sorted(n for n in names if n.split("/")[0] in _OPTIMIZERS and n not in want)
        if stray:
            raise CheckpointError(f"{path}: {stray[0]} is not a part of the optimizers the "
                                  "run's config builds")
        want |= _buffer_members(path, names, buffer, meta, int(meta["num_timesteps"]))
        want |= {"rng/torch": (np.dtype(np.uint8), tuple(torch.get_rng_state().shape)),
                 "rng/numpy": (np.dtype(np.uint32), (624,)),
                 "rng/python": (np.dtype(np.uint32), (625,))}
        n_info = _rows(path, names, "ep_info", 3)
        want["ep_info"] = (np.dtype(np.float64), (n_info, 3))
    missing = sorted(k for k in want if k not in names)
    if missing:
        raise CheckpointError(f"{path}: missing {', '.join(missing[:4])}"
                              + (" ..." if len(missing) > 4 else "")
                              + "; not a checkpoint of the agent the run's config builds")
    data = checks.read_npz(path, {k: (dt.kind, len(shape)) for k, (dt, shape) in want.items()},
                           {k: shape for k, (_, shape) in want.items()}, what="SB3 checkpoint")
    for k, (dt, _) in want.items():
        arr = data[k]
        if arr.dtype != dt:
            raise CheckpointError(f"{path}: {k} has dtype {arr.dtype}, the run's config "
                                  f"builds {dt}")
        if arr.dtype.kind == "f" and not np.all(np.isfinite(arr)):
            raise CheckpointError(f"{path}: {k} holds a NaN or an infinity")
    model.policy.load_state_dict({k: torch.from_numpy(np.ascontiguousarray(
        data[f"policy/{k}"])) for k in policy}, strict=True)
    if not training:
        return
    for prefix, opt in _optimizers(model).items():
        _load_optimizer(path, prefix, opt, data)
    with torch.no_grad():
        for k, t in extras.items():
            t.copy_(torch.from_numpy(np.array(data[f"extra/{k}"])))
    if buffer is not None:
        _load_buffer(path, buffer, data, meta)
    _restore_counters(path, model, meta)
    _restore_rngs(path, model, data, meta)


def _member_names(path: Path) -> set[str]:
    try:
        with zipfile.ZipFile(path) as zf:
            return {n.removesuffix(".npy") for n in zf.namelist()}
    except (zipfile.BadZipFile, OSError, ValueError, EOFError) as exc:
        raise CheckpointError(f"{path}: corrupt or truncated SB3 checkpoint ({exc})") from None


def _np_dtype(t: Any) -> np.dtype:
    import torch

    return np.dtype(torch.empty(0, dtype=t.dtype).numpy().dtype)


def _no_strangers(path: Path, names: set[str], prefix: str, want: dict[str, Any]) -> None:
    extra = sorted(n for n in names if n.startswith(prefix) and n not in want)
    if extra:
        raise CheckpointError(f"{path}: {extra[0]} is not a part of the agent the run's "
                              "config builds")


def _rows(path: Path, names: set[str], key: str, width: int) -> int:
    """The length of a member whose first axis is free (read from its header alone)."""
    if key not in names:
        return 0
    with zipfile.ZipFile(path) as zf, zf.open(f"{key}.npy") as f:
        try:
            version = np.lib.format.read_magic(f)
            read = np.lib.format.read_array_header_1_0 if version == (1, 0) else \
                np.lib.format.read_array_header_2_0
            shape = read(f)[0]
        except ValueError as exc:
            raise CheckpointError(f"{path}: member {key!r} is corrupt ({exc})") from None
    if len(shape) != 2 or shape[1] != width or not 0 <= shape[0] <= 100_000:
        raise CheckpointError(f"{path}: {key} has shape {shape}, expected (n, {width})")
    return int(shape[0])


def _optimizer_members(path: Path, names: set[str], prefix: str, opt: Any
                       ) -> dict[str, tuple[np.dtype, tuple[int, ...]]]:
    """The state members of the optimizer ``opt`` (stored under ``prefix``) present, each
    checked against its parameter: the same keys for every parameter (none before the
    first update), ``step`` a scalar."""
    params = [p for g in opt.param_groups for p in g["params"]]
    found: dict[int, set[str]] = {}
    for n in names:
        if not n.startswith(f"{prefix}/"):
            continue
        parts = n.split("/")
        if len(parts) != 3 or not parts[1].isdigit() or int(parts[1]) >= len(params) \
                or parts[2] not in _OPTIMIZER_KEYS:
            raise CheckpointError(f"{path}: {n} is not a part of the optimizers the run's "
                                  "config builds")
        found.setdefault(int(parts[1]), set()).add(parts[2])
    if found and (len(found) != len(params) or len({frozenset(v) for v in found.values()}) != 1
                  or "step" not in next(iter(found.values()))):
        raise CheckpointError(f"{path}: the state of {prefix} covers {len(found)} of "
                              f"{len(params)} parameters unevenly")
    out = {}
    for i, keys in found.items():
        p = params[i]
        for k in keys:
            out[f"{prefix}/{i}/{k}"] = (_np_dtype(p), () if k == "step" else tuple(p.shape))
    return out


def _load_optimizer(path: Path, prefix: str, opt: Any, data: dict[str, np.ndarray]) -> None:
    import torch

    state: dict[int, dict[str, Any]] = {}
    for k, arr in data.items():
        if k.startswith(f"{prefix}/"):
            _, i, key = k.split("/")
            if key == "step" and not float(arr) >= 0:
                raise CheckpointError(f"{path}: {k} = {float(arr)}: expected >= 0")
            state.setdefault(int(i), {})[key] = torch.from_numpy(np.array(arr))
    current = opt.state_dict()
    try:
        opt.load_state_dict({"state": state, "param_groups": current["param_groups"]})
    except (ValueError, RuntimeError, KeyError) as exc:
        raise CheckpointError(f"{path}: the state of {prefix} does not fit ({exc})") from None


def _buffer_members(path: Path, names: set[str], buffer: Any, meta: dict[str, Any],
                    num_timesteps: int) -> dict[str, tuple[np.dtype, tuple[int, ...]]]:
    stored = {n for n in names if n.startswith("buffer/")}
    if buffer is None:
        if stored or meta["buffer_pos"] is not None:
            raise CheckpointError(f"{path}: holds a replay buffer, the run's config builds "
                                  "an agent without one")
        return {}
    pos, full = meta["buffer_pos"], meta["buffer_full"]
    size = int(buffer.buffer_size)
    if not (isinstance(pos, int) and not isinstance(pos, bool) and 0 <= pos < size
            and isinstance(full, bool)):
        raise CheckpointError(f"{path}: meta buffer_pos = {pos!r}, buffer_full = {full!r}: "
                              f"expected a position in [0, {size}) and true or false")
    rows = size if full else pos
    if rows > max(num_timesteps, 0) * buffer.n_envs:
        raise CheckpointError(f"{path}: a replay buffer of {rows} rows after "
                              f"{num_timesteps} env steps")
    want = {}
    for name in _BUFFER_FIELDS:
        arr = getattr(buffer, name, None)
        if arr is not None:
            want[f"buffer/{name}"] = (arr.dtype, (rows, *arr.shape[1:]))
    _no_strangers(path, names, "buffer/", want)
    return want


def _load_buffer(path: Path, buffer: Any, data: dict[str, np.ndarray], meta: dict[str, Any]
                 ) -> None:
    from gymnasium import spaces

    acts, space = data["buffer/actions"], buffer.action_space
    if isinstance(space, spaces.Discrete):
        n_actions = int(space.n)
        if acts.size and (acts.min() < 0 or acts.max() >= n_actions):
            raise CheckpointError(f"{path}: buffer/actions outside [0, {n_actions})")
    elif acts.size and np.abs(acts).max() > _SCALED_BOUND:
        raise CheckpointError(f"{path}: buffer/actions outside [-1, 1] (a Box action is "
                              "stored scaled)")
    if isinstance(buffer.observation_space, spaces.Discrete):
        n = int(buffer.observation_space.n)
        for k in ("buffer/observations", "buffer/next_observations"):
            o = data.get(k)
            if o is not None and o.size and (o.min() < 0 or o.max() >= n):
                raise CheckpointError(f"{path}: {k} outside the {n} discrete states")
    for k in ("buffer/dones", "buffer/timeouts"):
        if not np.all((data[k] == 0) | (data[k] == 1)):
            raise CheckpointError(f"{path}: {k} holds values other than 0 and 1")
    for name in _BUFFER_FIELDS:
        if f"buffer/{name}" in data:
            arr = data[f"buffer/{name}"]
            getattr(buffer, name)[:len(arr)] = arr
    buffer.pos, buffer.full = int(meta["buffer_pos"]), bool(meta["buffer_full"])


def _restore_counters(path: Path, model: Any, meta: dict[str, Any]) -> None:
    model.num_timesteps = int(meta["num_timesteps"])
    model._n_updates = int(meta["n_updates"])
    model._episode_num = int(meta["episode_num"])
    model._current_progress_remaining = float(meta["progress_remaining"])
    if hasattr(model, "_n_calls"):
        n = meta["n_calls"]
        if not (isinstance(n, int) and not isinstance(n, bool) and n >= 0):
            raise CheckpointError(f"{path}: meta n_calls = {n!r}: expected an integer >= 0")
        model._n_calls = n
    if hasattr(model, "exploration_rate"):
        e = meta["exploration_rate"]
        if not (isinstance(e, int | float) and not isinstance(e, bool) and 0 <= e <= 1):
            raise CheckpointError(f"{path}: meta exploration_rate = {e!r}: expected a "
                                  "number in [0, 1]")
        model.exploration_rate = float(e)


def _restore_rngs(path: Path, model: Any, data: dict[str, np.ndarray],
                  meta: dict[str, Any]) -> None:
    """torch's, numpy's and Python's global generators, the action space's and each env's
    (whose next reset then draws the next start of its stream, not its seed's first)."""
    from collections import deque

    import torch

    try:
        torch.set_rng_state(torch.from_numpy(np.array(data["rng/torch"])))
        npr = meta["numpy_rng"]
        np.random.set_state(("MT19937", data["rng/numpy"], int(npr["pos"]),
                             int(npr["has_gauss"]), float(npr["gauss"])))
        gauss = meta["python_gauss_next"]
        random.setstate((3, tuple(int(v) for v in data["rng/python"]),
                         None if gauss is None else float(gauss)))
        model.action_space.np_random.bit_generator.state = _pcg64(meta["action_space_rng"])
        env = model.get_env()
        rngs = meta["env_rngs"]
        if env is not None and rngs is not None:
            gens = env.get_attr("np_random")
            if len(rngs) != len(gens):
                raise ValueError(f"{len(rngs)} env states for {len(gens)} envs")
            for g, s in zip(gens, rngs, strict=True):
                g.bit_generator.state = _pcg64(s)
            inner = getattr(env, "venv", env)
            inner._seeds = [None] * inner.num_envs  # no reseeding at learn()'s first reset
    except (ValueError, TypeError, KeyError, OverflowError, RuntimeError) as exc:
        raise CheckpointError(f"{path}: corrupt random-generator state ({exc})") from None
    stats = deque(maxlen=model._stats_window_size)
    for r, n, t in data["ep_info"][-model._stats_window_size:]:
        stats.append({"r": float(r), "l": int(n), "t": float(t)})
    model.ep_info_buffer = stats
    model.ep_success_buffer = deque(maxlen=model._stats_window_size)  # the env reports none


def _pcg64(state: Any) -> dict[str, Any]:
    if not isinstance(state, dict) or state.get("bit_generator") != "PCG64":
        raise ValueError("not a PCG64 state")
    return state
