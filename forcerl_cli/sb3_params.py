"""Hyperparameters of the Stable-Baselines3 learners (the ``sb3:`` section of an experiment).

The keys are the keyword arguments of the algorithm's constructor (``inspect.signature`` of
``stable_baselines3.DQN`` / ``PPO`` / ``A2C`` / ``SAC`` / ``TD3``), checked against its
annotations: an unknown key gets the nearest valid one suggested, an ill-typed value one
line naming what is allowed.  forcerl's own keys: ``n_envs`` (parallel environments of PPO
and A2C) and ``tensorboard`` (true: SB3's TensorBoard log in the run folder's
``tensorboard/``, which ``resume`` continues; it needs the ``tensorboard`` package).
``verbose`` is SB3's (0 silent, 1 its training table, 2 also debug lines), printed on
stderr so that stdout (``--json``) stays clean.  Keys that forcerl sets itself
(``policy``, ``env``, ``seed``, ``device``, ``tensorboard_log``, ...) are refused.
SAC's and TD3's ``action_noise`` (an object in SB3) is a number here: the standard
deviation of Gaussian noise added to each component of the action in its [-1, 1] scale
(SB3's ``NormalActionNoise``), or null (none, SB3's default).

**Actions.**  DQN needs discrete actions (a force direction's index), SAC and TD3
continuous ones (a Box(3) force of an experiment in space with ``control.actions:
continuous``); PPO and A2C take either.  Any other pairing is one ``ConfigError`` naming
``learning.algorithm``, its value and the algorithms the actions allow (``resolve``).

``DEFAULTS`` are tuned for the planar task (6 steps of 0.5 s per episode, budgets of 1,000
to 10,000 episodes = 6,000 to 60,000 environment steps).  Starting point: the rl-zoo3
hyperparameters for CartPole-v1 (a short-horizon discrete-action task of similar size), with
the horizon-dependent keys scaled to our budgets; then a small search on seeds 100-102 (not
the table's seeds), documented in docs/deep-rl.md.  SAC and TD3 have no planar task, and
an experiment in space (``spatial=True``) starts every algorithm from SB3's own defaults,
written out (``constructor_defaults``: every default of the constructor that a YAML file
can hold, so that config.yaml records what trained, whatever a later SB3 changes), with
``SPATIAL_DEFAULTS`` over them (empty until a measurement gives a reason to change one).

Importing this module is cheap; Stable-Baselines3 is imported only to check a config that
chooses one of its algorithms.  Without it installed, that config gets one line saying
what to install.
"""

from __future__ import annotations

import collections.abc
import inspect
import math
import types
import typing
from collections.abc import Callable, Mapping
from typing import Any

from forcerl_cli.errors import ConfigError, suggest

ALGORITHMS = ("dqn", "ppo", "a2c", "sac", "td3")
DISCRETE_ONLY = ("dqn",)
"""algorithms whose action is an index (a force direction)"""
CONTINUOUS_ONLY = ("sac", "td3")
"""algorithms whose action is a Box (a force vector)"""
TABLE = "q_learning"
ACTIONS = ("discrete", "continuous")
INSTALL_HINT = ("pip install -e '.[sb3]' (Stable-Baselines3 and a CPU torch: "
                "pip install 'stable-baselines3>=2.9,<2.10' torch==2.13.0)")
TENSORBOARD_HINT = "pip install -e '.[sb3]' (or pip install 'tensorboard>=2.22,<3')"
# set by forcerl itself, never from the experiment
RESERVED = ("policy", "env", "seed", "device", "tensorboard_log", "_init_setup_model",
            "replay_buffer_class", "rollout_buffer_class")
RESERVED_HINTS = {"tensorboard_log": "set by forcerl: sb3.tensorboard: true logs into the run "
                                     "folder's tensorboard/"}
OWN_KEYS = {"n_envs": int, "tensorboard": bool}
"""forcerl's keys in the sb3 section: n_envs = parallel environments (PPO, A2C),
tensorboard = SB3's TensorBoard log in the run folder"""
_POSITIVE = (lambda v: v > 0, "must be > 0")
_NONNEGATIVE = (lambda v: v >= 0, "must be >= 0")
_FRACTION = (lambda v: 0 <= v <= 1, "must be in [0, 1]")
_COUNT = (lambda v: v >= 1, "must be >= 1")
BOUNDS: dict[str, tuple[Callable[[float], bool], str]] = {
    "learning_rate": _POSITIVE, "max_grad_norm": _POSITIVE, "clip_range": _POSITIVE,
    "gamma": _FRACTION, "gae_lambda": _FRACTION, "exploration_fraction": _FRACTION,
    "exploration_initial_eps": _FRACTION, "exploration_final_eps": _FRACTION,
    "tau": (lambda v: 0 < v <= 1, "must be in (0, 1]"),
    "ent_coef": _NONNEGATIVE, "vf_coef": _NONNEGATIVE, "learning_starts": _NONNEGATIVE,
    "batch_size": _COUNT, "n_steps": _COUNT, "n_epochs": _COUNT, "buffer_size": _COUNT,
    "target_update_interval": _COUNT, "train_freq": _COUNT, "n_envs": _COUNT,
    "policy_delay": _COUNT, "target_policy_noise": _NONNEGATIVE, "action_noise": _NONNEGATIVE,
    "target_noise_clip": _NONNEGATIVE,
    "gradient_steps": (lambda v: v >= 1 or v == -1, "must be >= 1 or -1 (as many as steps)"),
    "verbose": (lambda v: v in (0, 1, 2),
                "must be 0 (silent), 1 (SB3's training table) or 2 (also debug lines)"),
}
"""the allowed values of the numeric hyperparameters (a number given for them is checked)"""
ACTION_DIM = 3
"""the continuous action's components (a tool force): the size of ``action_noise``"""
ACTIVATIONS = ("tanh", "relu", "elu", "leaky_relu")
"""policy_kwargs.activation_fn may name one of these (torch.nn.Tanh, ReLU, ...)"""

DEFAULTS: dict[str, dict[str, Any]] = {
    "dqn": {
        "learning_rate": 1.0e-3,
        "buffer_size": 50_000,
        "learning_starts": 500,
        "batch_size": 64,
        "gamma": 0.9,
        "train_freq": 4,
        "gradient_steps": 1,
        "target_update_interval": 250,
        "exploration_fraction": 0.3,
        "exploration_final_eps": 0.05,
        "policy_kwargs": {"net_arch": [128, 128]},
    },
    "ppo": {
        "n_envs": 8,
        "learning_rate": 1.0e-3,
        "n_steps": 32,
        "batch_size": 64,
        "n_epochs": 10,
        "gamma": 0.9,
        "gae_lambda": 0.8,
        "ent_coef": 0.01,
        "policy_kwargs": {"net_arch": [64, 64]},
    },
    "a2c": {
        "n_envs": 8,
        "learning_rate": 3.0e-3,
        "n_steps": 5,
        "gamma": 0.9,
        "ent_coef": 0.01,
        "policy_kwargs": {"net_arch": [64, 64]},
    },
    "sac": {},
    "td3": {},
}
"""the planar task's defaults (SAC and TD3: SB3's own; they need the continuous actions
that only an experiment in space has)"""
SPATIAL_DEFAULTS: dict[str, dict[str, Any]] = {a: {} for a in ALGORITHMS}
"""an experiment in space: changes to SB3's own defaults (``constructor_defaults``)"""
NOT_FILLED = ("verbose", "policy_kwargs", "replay_buffer_kwargs", "rollout_buffer_kwargs",
              "stats_window_size")
"""constructor keys whose SB3 default ``constructor_defaults`` leaves implicit (output, the
policy's own network defaults, buffer internals, the logger's window)"""
_AUTO_KEYS = ("ent_coef", "target_entropy")
"""SAC's keys that take a number or the text ``auto`` (``ent_coef`` also ``auto_<start>``)"""


def algorithm_class(algorithm: str) -> type:
    """The SB3 class of ``algorithm``; without SB3 installed, a one-line ``ConfigError``."""
    try:
        import stable_baselines3
    except ImportError:
        raise ConfigError(f"learning.algorithm = {algorithm!r} needs Stable-Baselines3, which "
                          f"is not installed: {INSTALL_HINT}") from None
    return getattr(stable_baselines3, algorithm.upper())


def action_problem(algorithm: str, actions: str, spatial: bool) -> str | None:
    """Why ``algorithm`` cannot act on ``actions`` (``discrete`` or ``continuous``), or None.
    ``spatial``: an experiment in space (only there can actions be continuous)."""
    need = _needs(algorithm)
    if need is None or need == actions:
        return None
    fit = [a for a in (TABLE, *ALGORITHMS) if _needs(a) in (None, actions)]
    where = ("control.actions: continuous, an experiment in space" if not spatial
             else f"control.actions: {need}")
    here = (f"this experiment's control.actions is {actions}" if spatial
            else "a planar experiment's actions are discrete")
    return (f"learning.algorithm = {algorithm!r}: {_name(algorithm)} needs {need} actions "
            f"({where}); {here}: choose one of {', '.join(fit)}")


def _needs(algorithm: str) -> str | None:
    """The actions ``algorithm`` needs, or None if it takes either."""
    if algorithm in CONTINUOUS_ONLY:
        return "continuous"
    return "discrete" if algorithm in DISCRETE_ONLY or algorithm == TABLE else None


def _name(algorithm: str) -> str:
    return "the Q-table" if algorithm == TABLE else algorithm.upper()


def resolve(algorithm: str, given: Mapping[str, Any], source: str = "<config>", *,
            spatial: bool = False, actions: str | None = None) -> dict[str, Any]:
    """The sb3 section with the defaults of ``algorithm`` filled in, or a ``ConfigError``.
    ``spatial``: an experiment in space (``SPATIAL_DEFAULTS``); ``actions``: its
    ``control.actions``, checked against the algorithm (None: the config checks them)."""
    why = None if actions is None else action_problem(algorithm, actions, spatial)
    if why:
        raise ConfigError(f"{source}: {why}")
    if algorithm not in ALGORITHMS:
        if given:
            raise ConfigError(f"{source}: sb3 = {dict(given)!r}: hyperparameters of an SB3 "
                              f"learner; learning.algorithm is {algorithm!r} (choose one of "
                              f"{', '.join(ALGORITHMS)})")
        return {}
    params = _constructor_parameters(algorithm)  # SB3 installed, or the one line saying so
    problems = []
    given = dict(given)
    for key, value in list(given.items()):
        key = str(key)
        hint, unknown = _annotation(algorithm, params, key)
        if not unknown:
            # SAC's "auto" keys take text too: a number spelled as text is still a number
            given[key] = value = _number_from_text(value, float if key in _AUTO_KEYS else hint)
        if unknown:
            problems.append(f"{source}: sb3.{key} = {value!r}: {unknown}" if key in RESERVED
                            else f"{source}: {unknown}")
        else:
            why = (_type_problem(key, value, hint) or _bound_problem(key, value)
                   or _auto_problem(key, value))
            if why:
                problems.append(f"{source}: sb3.{key} = {value!r}: {why}")
    if given.get("tensorboard") is True and not _tensorboard_installed():
        problems.append(f"{source}: sb3.tensorboard = True: needs TensorBoard, which is not "
                        f"installed: {TENSORBOARD_HINT}")
    if problems:
        raise ConfigError(problems)
    out = (constructor_defaults(algorithm) | SPATIAL_DEFAULTS[algorithm] if spatial
           else dict(DEFAULTS[algorithm]))
    out.update({str(k): v for k, v in given.items()})
    return out


def constructor_defaults(algorithm: str) -> dict[str, Any]:
    """SB3's defaults of ``algorithm``'s constructor that an experiment may set and a YAML
    file can hold (numbers, texts, flags, null), but ``NOT_FILLED``."""
    out = {}
    for key, p in _constructor_parameters(algorithm).items():
        v = p.default
        if key == "self" or key in RESERVED or key in NOT_FILLED or v is p.empty:
            continue
        if v is None or isinstance(v, bool | int | float | str):
            out[key] = v
    return out


def _number_from_text(value: Any, hint: Any) -> Any:
    """``value``, or the number a text spells where ``hint`` takes a number but no text:
    YAML 1.1 reads ``3e-4`` and ``1e6`` (no dot) as strings, where the config's own fields
    take them as numbers."""
    if not isinstance(value, str) or _fits(value, hint):
        return value
    try:
        number = float(value)
    except ValueError:
        return value
    if _fits(number, hint):
        return number
    if number.is_integer() and _fits(int(number), hint):
        return int(number)
    return value


def _tensorboard_installed() -> bool:
    try:
        import tensorboard  # noqa: F401 (what SB3's TensorBoard writer needs)
    except ImportError:
        return False
    return True


def _auto_problem(key: str, value: Any) -> str | None:
    """SAC's ``ent_coef`` and ``target_entropy`` as text: ``auto`` (``ent_coef`` also
    ``auto_<start>``, a learned coefficient starting at that number > 0)."""
    if key not in _AUTO_KEYS or not isinstance(value, str) or value == "auto":
        return None
    start = value.removeprefix("auto_") if key == "ent_coef" else None
    try:
        if start is not None and start != value and math.isfinite(float(start)) \
                and float(start) > 0:
            return None
    except ValueError:
        pass
    return ("must be a number >= 0, auto or auto_<start> (a learned coefficient from "
            "start > 0)" if key == "ent_coef" else "must be a number or auto")


def _bound_problem(key: str, value: Any) -> str | None:
    number = isinstance(value, int | float) and not isinstance(value, bool)
    if not number or key not in BOUNDS:
        return None
    ok, allowed = BOUNDS[key]
    return None if math.isfinite(value) and ok(value) else allowed


def _constructor_parameters(algorithm: str) -> Mapping[str, inspect.Parameter]:
    return inspect.signature(algorithm_class(algorithm).__init__).parameters


def _annotation(algorithm: str, params: Mapping[str, inspect.Parameter], key: str
                ) -> tuple[Any, str | None]:
    """(the annotation of ``algorithm``'s keyword ``key``, None) or (None, why it is not one
    the experiment may set); ``params``: ``_constructor_parameters(algorithm)``."""
    if key in RESERVED:
        return None, RESERVED_HINTS.get(key, "set by forcerl, not by the experiment")
    if key in OWN_KEYS:
        return OWN_KEYS[key], None
    if key == "action_noise" and key in params:
        return float | None, None  # a number here (the noise's std), an object in SB3
    if key in params and key != "self":
        return params[key].annotation, None
    valid = [n for n in params if n not in RESERVED and n != "self"] + list(OWN_KEYS)
    return None, f"unknown key sb3.{key} for {algorithm}{suggest(key, valid, '')}"


def key_kind(algorithm: str, key: str, source: str = "<space>") -> type:
    """What a search space may sample for ``sb3.KEY`` of ``algorithm``: ``float`` when the
    constructor takes any number there, ``int`` when only integers, else ``bool``, ``str``
    or ``object`` (categorical choices only).  A key it does not take: one ``ConfigError``
    line."""
    if algorithm not in ALGORITHMS:
        raise ConfigError(f"{source}: sb3.{key}: hyperparameter of an SB3 learner, but the "
                          f"experiment's learning.algorithm is {algorithm!r} (choose one of "
                          f"{', '.join(ALGORITHMS)})")
    hint, unknown = _annotation(algorithm, _constructor_parameters(algorithm), key)
    if unknown:
        raise ConfigError(f"{source}: sb3.{key}: {unknown}" if key in RESERVED
                          else f"{source}: {unknown}")
    if key == "policy_kwargs":
        return object
    for probe, kind in ((0.5, float), (1, int), (True, bool), ("a", str)):
        if _fits(probe, hint):
            return kind
    return object


# -- type checks ---------------------------------------------------------------------------
def _type_problem(key: str, value: Any, hint: Any) -> str | None:
    """None if ``value`` (parsed YAML) fits the annotation ``hint``, else what is allowed."""
    if key == "policy_kwargs":
        return _policy_kwargs_problem(value)
    if _fits(value, hint):
        return None
    return f"must be {_describe(hint)}"


_SIMPLE: dict[Any, Callable[[Any], bool]] = {
    type(None): lambda v: v is None,
    bool: lambda v: isinstance(v, bool),
    int: lambda v: isinstance(v, int) and not isinstance(v, bool),
    float: lambda v: isinstance(v, int | float) and not isinstance(v, bool),
    str: lambda v: isinstance(v, str),
    dict: lambda v: isinstance(v, Mapping),
}
"""what a YAML value must be to fit a plain annotation"""


def _fits(value: Any, hint: Any) -> bool:
    if hint is inspect.Parameter.empty or hint is Any:
        return True
    if isinstance(hint, type) and hint in _SIMPLE:
        return _SIMPLE[hint](value)
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        return any(_fits(value, h) for h in typing.get_args(hint))
    if origin is tuple:
        args = typing.get_args(hint)
        return (isinstance(value, list | tuple) and len(value) == len(args)
                and all(_fits(v, h) for v, h in zip(value, args, strict=True)))
    if origin in (dict, collections.abc.Mapping):
        return isinstance(value, Mapping)
    if origin is list:
        return isinstance(value, list)
    return False  # callables, classes, devices: not from a YAML file


def _describe(hint: Any) -> str:
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        parts = [_describe(h) for h in typing.get_args(hint)]
        return " or ".join(p for p in parts if p)
    if hint is type(None):
        return "null"
    words = {bool: "true or false", int: "an integer", float: "a number", str: "a string"}
    if hint in words:
        return words[hint]
    if origin is tuple:
        return "a list [" + ", ".join(_describe(h) for h in typing.get_args(hint)) + "]"
    if origin in (dict, collections.abc.Mapping):
        return "a mapping"
    return ""


def _policy_kwargs_problem(value: Any) -> str | None:
    if not isinstance(value, Mapping):
        return "must be a mapping such as {net_arch: [64, 64]}"
    act = value.get("activation_fn")
    if act is not None and act not in ACTIVATIONS:
        return f"activation_fn must be one of {', '.join(ACTIVATIONS)}"
    arch = value.get("net_arch")
    if arch is not None and not (
            (isinstance(arch, list) and all(isinstance(n, int) and n > 0 for n in arch))
            or (isinstance(arch, Mapping) and all(
                isinstance(v, list) and all(isinstance(n, int) and n > 0 for n in v)
                for v in arch.values()))):
        return "net_arch must be a list of layer widths such as [64, 64] (or {pi: [..], " \
               "vf: [..]})"
    return None


def constructor_kwargs(sb3: Mapping[str, Any]) -> dict[str, Any]:
    """The resolved section as keyword arguments of the SB3 class (lists to tuples,
    activation names to torch classes, forcerl's own keys removed)."""
    out: dict[str, Any] = {}
    for key, value in sb3.items():
        if key in OWN_KEYS:
            continue
        if key == "train_freq" and isinstance(value, list):
            value = tuple(value)
        if key == "action_noise" and value is not None:
            import numpy as np
            from stable_baselines3.common.noise import NormalActionNoise

            value = NormalActionNoise(np.zeros(ACTION_DIM), np.full(ACTION_DIM, float(value)))
        if key == "policy_kwargs":
            value = dict(value)
            if "activation_fn" in value:
                import torch

                value["activation_fn"] = {"tanh": torch.nn.Tanh, "relu": torch.nn.ReLU,
                                          "elu": torch.nn.ELU, "leaky_relu": torch.nn.LeakyReLU
                                          }[value["activation_fn"]]
        out[key] = value
    return out
