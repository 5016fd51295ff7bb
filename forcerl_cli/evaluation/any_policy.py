"""The evaluation protocol through the environment, for any policy.

``evaluate_policy`` drives ``WallPushEnv`` with whatever chooses the actions: a Python
callable ``obs -> action``, any object with Stable-Baselines3's
``predict(obs, deterministic=True)``, or the protocol's own ``Policy`` (the learned table,
the random and constant baselines).  Everything else is the protocol of ``evaluate`` in
``protocol.py``: the same starts (``evaluation.seed``), horizon, outcome categories,
Wilson intervals and force hand-over, and the same ``EvaluationResult``.  The compiled
``evaluate`` stays the fast path for the table and the baselines; a test shows both give the
same per-start outcomes.

The protocol runs to its horizon (``evaluation.duration``) past the env's own episode end,
so it steps the unwrapped env with ``WallPushEnv.advance``: one action per step duration
(``lookup: step``; a policy outside the compiled path cannot be asked every substep).  With
``hold_force`` the step that reaches success stops at that substep and the force regulator
takes over from there, on the same state.
"""

from __future__ import annotations

import importlib
import importlib.util
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from forcerl_cli.config import ExperimentConfig
from forcerl_cli.errors import EvaluationError
from forcerl_cli.evaluation.handover import hand_over, handover_metrics
from forcerl_cli.evaluation.options import chosen_starts, horizon
from forcerl_cli.evaluation.policies import Policy, check_guide
from forcerl_cli.evaluation.results import EvaluationResult, StartResult, start_result
from forcerl_cli.sim import layouts as lay
from forcerl_cli.sim.compiled import CompiledArm, start_rng

Actor = Callable[[Any], Any]


def policy_label(policy: Any) -> str:
    """A name for tables and file names: the ``Policy`` name, or the callable's name."""
    if isinstance(policy, Policy):
        return policy.name
    name = getattr(policy, "__name__", None) or type(policy).__name__
    return str(name)


def _actors(cfg: ExperimentConfig, policy: Any, guide: np.ndarray | None,
            observation: str) -> Callable[[int], Actor]:
    """Start index -> the function choosing the actions from observations for that start."""
    n_actions = cfg.control.n_actions
    if isinstance(policy, Policy):
        if policy.kind == "greedy":
            if observation != "discrete":
                raise EvaluationError("policy greedy reads the learner's state: use "
                                      "observation='discrete'")
            table = check_guide(cfg, policy, guide)
            return lambda i: (lambda s: table[s])
        if policy.kind == "constant":
            return lambda i: (lambda obs: policy.action)
        if policy.kind == "random":
            def random_actor(i: int) -> Actor:
                # the compiled path's draws: one uniform per step from its own generator
                rng = start_rng(cfg, i)
                return lambda obs: min(n_actions - 1, int(rng.random() * n_actions))
            return random_actor
        raise EvaluationError(f"policy {policy.name!r}: greedy, random or constant only")
    predict = getattr(policy, "predict", None)
    if callable(predict):
        def predicted(obs: Any) -> Any:
            out = predict(obs, deterministic=True)
            if not isinstance(out, tuple | list) or len(out) != 2:
                raise EvaluationError(f"policy {policy_label(policy)!r}: predict() returned "
                                      f"{_shown(out)}: must be (action, state), as "
                                      "Stable-Baselines3's")
            return out[0]
        return lambda i: predicted
    if callable(policy):
        return lambda i: policy
    raise EvaluationError(f"policy {policy_label(policy)!r}: must be a callable obs -> action "
                          "or have predict(obs, deterministic=True) (Stable-Baselines3)")


def _shown(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _call(act: Actor, obs: Any, label: str) -> Any:
    """``act(obs)``; whatever the policy's own code raises (``sys.exit`` included) is one
    error naming the policy, not a traceback or a silent exit."""
    try:
        return act(obs)
    except EvaluationError:
        raise
    except SystemExit as exc:
        raise EvaluationError(f"policy {label!r} called sys.exit({exc.code!r}) while choosing "
                              "an action; nothing was written") from None
    except Exception as exc:  # noqa: BLE001 - the user's code: any error is theirs
        raise EvaluationError(f"policy {label!r} raised {type(exc).__name__}: {exc}") from None


def _action(raw: Any, n_actions: int, label: str) -> int:
    try:
        a = np.asarray(raw)
    except Exception:  # noqa: BLE001 - an object numpy cannot hold
        a = np.asarray(None, dtype=object)
    if a.size != 1:
        raise EvaluationError(f"policy {label!r} returned {_shown(raw)}: must be one action")
    value = a.reshape(-1)[0]
    if isinstance(value, bool | np.bool_) or not isinstance(value, int | float | np.integer
                                                             | np.floating):
        raise EvaluationError(f"policy {label!r} returned {_shown(raw)}: must be an integer "
                              f"action in [0, {n_actions})")
    if not (float(value).is_integer() and 0 <= value < n_actions):
        raise EvaluationError(f"policy {label!r} returned action {value!r}: must be an "
                              f"integer in [0, {n_actions})")
    return int(value)


def evaluate_policy(cfg: ExperimentConfig, policy: Any, *, observation: str = "discrete",
                    guide: np.ndarray | None = None, n_starts: int | None = None,
                    starts: np.ndarray | None = None, duration: float | None = None,
                    lookup: str | None = None, hold_force: float | None = None,
                    name: str | None = None) -> EvaluationResult:
    """Run the test simulation of any ``policy`` through ``WallPushEnv`` from every start.

    Parameters
    ----------
    policy : a callable ``obs -> action``, an object with ``predict(obs,
        deterministic=True)`` (e.g. a Stable-Baselines3 model), or a ``protocol.Policy``.
    observation : what the policy sees: ``discrete`` (the learner's state index) or
        ``continuous`` (the env's float32 vector, see ``WallPushEnv``).
    guide : flat guide table, shape (n_states,), for ``Policy(kind="greedy")``.
    starts, n_starts, duration, hold_force : as ``protocol.evaluate``.
    lookup : ``step`` only (the default); ``substep`` is the compiled path's.
    name : the policy's name in the result (default: its ``__name__`` or class name).
    """
    from forcerl_cli.envs.wallpush import WallPushEnv

    lookup = cfg.evaluation.lookup if lookup is None else lookup
    if lookup != "step":
        raise EvaluationError(f"lookup = {lookup!r}: a policy outside the compiled path "
                              "chooses once per step duration: use step")
    n_total, _ = horizon(cfg, duration, lookup, hold_force)
    label = name or policy_label(policy)
    actor_for = _actors(cfg, policy, guide, observation)
    starts, seed = chosen_starts(cfg, starts, n_starts)
    env = WallPushEnv(cfg, observation=observation)
    rows = [_env_start(env, actor_for(i), label, i, q, n_total, hold_force)
            for i, q in enumerate(starts)]
    result_policy = policy if isinstance(policy, Policy) else Policy(kind=_slug(label))
    return EvaluationResult(policy=result_policy, duration_s=n_total * cfg.simulation.dt,
                            lookup=lookup, evaluation_seed=seed, hold_force_n=hold_force,
                            starts=tuple(rows))


@dataclass
class _Events:
    """The events of one start so far, as substeps from the start (-1 = never)."""

    first_contact: int = -1
    recess: int = -1
    success: int = -1
    f0: float = 0.0
    """normal contact force at success [N]"""
    peak: float = 0.0
    last: float = 0.0
    status: int = lay.OK
    k: int = 0
    """substeps simulated"""

    def add(self, e: lay.StepEvents) -> None:
        """One ``WallPushEnv.advance`` (its substeps count from its own start)."""
        if self.first_contact < 0 and e.contact_k >= 0:
            self.first_contact = self.k + int(e.contact_k)
        if self.recess < 0 and e.recess_k >= 0:
            self.recess = self.k + int(e.recess_k)
        if self.success < 0 and e.success_k >= 0:
            self.success = self.k + int(e.success_k)
            self.f0 = e.f_success
        self.peak = max(self.peak, e.peak)
        self.last = e.last
        self.k += int(e.nsim)
        self.status = int(e.status)


def _env_start(env: Any, act: Actor, label: str, i: int, q: np.ndarray, n_total: int,
               hold_force: float | None) -> StartResult:
    """Start number ``i`` through the env, handed over at success to the force regulator
    with ``hold_force``."""
    cfg, hand = env.cfg, hold_force is not None
    obs, _ = env.reset(options={"q": (float(q[0]), float(q[1]))})
    ev, nsub = _Events(), cfg.simulation.substeps_per_step
    while ev.k < n_total:
        a = _action(_call(act, obs, label), cfg.control.n_actions, label)
        ev.add(env.advance(a, min(nsub, n_total - ev.k), stop_at_success=hand))
        if ev.status != lay.OK or (hand and ev.success >= 0):
            break
        obs = env.current_observation()
    metrics = None
    if hold_force is not None and ev.status == lay.OK and ev.success >= 0 and ev.k < n_total:
        # k is the substep after success: the regulator takes over from this state
        arm = CompiledArm(cfg, params=env.params)
        ev.status, phase2 = hand_over(cfg, arm, env.state, ev.k, n_total - ev.k, hold_force,
                                      ev.f0)
        if len(phase2):
            force = np.hypot(phase2["fx"], phase2["fy"])
            ev.peak, ev.last = max(ev.peak, float(force.max())), float(force[-1])
        metrics = handover_metrics(cfg, phase2, hold_force, ev.f0)
    return start_result(cfg, i, q, blown_up=ev.status != lay.OK,
                        first_contact=ev.first_contact, recess=ev.recess, success=ev.success,
                        peak=ev.peak, last=ev.last, handover=metrics)


def _slug(label: str) -> str:
    return label.replace(":", ".").replace("/", "-").replace(" ", "-")


def load_policy(spec: str) -> Any:
    """``module:attr`` or ``path/to/file.py:attr`` -> that object (a policy).

    A module name is looked up from the current directory first, as ``python -m`` does.
    """
    module_name, sep, attr = spec.rpartition(":")
    if not sep or not module_name or not attr:
        raise EvaluationError(f"policy {spec!r}: a Python policy is MODULE:ATTR or "
                              "FILE.py:ATTR, e.g. my_policies:push_right")
    if module_name.endswith(".py"):
        path = Path(module_name)
        if not path.is_file():
            raise EvaluationError(f"policy {spec!r}: no such file {path}")
        mod_spec = importlib.util.spec_from_file_location(path.stem, path)
        if mod_spec is None or mod_spec.loader is None:
            raise EvaluationError(f"policy {spec!r}: cannot load {path} as Python")
        module = importlib.util.module_from_spec(mod_spec)
        try:
            mod_spec.loader.exec_module(module)
        except SystemExit as exc:
            raise EvaluationError(f"policy {spec!r}: {path} called sys.exit({exc.code!r}) "
                                  "when loaded") from None
        except Exception as exc:  # noqa: BLE001 - the user's file: any error is theirs
            raise EvaluationError(f"policy {spec!r}: loading {path} raised "
                                  f"{type(exc).__name__}: {exc}") from None
    else:
        sys.path.insert(0, str(Path.cwd()))
        try:
            module = importlib.import_module(module_name)
        except ModuleNotFoundError as exc:
            raise EvaluationError(f"policy {spec!r}: no module named {exc.name!r} (run from "
                                  "the folder that holds it, or give FILE.py:ATTR)") from None
        except SystemExit as exc:
            raise EvaluationError(f"policy {spec!r}: module {module_name!r} called "
                                  f"sys.exit({exc.code!r}) when imported") from None
        except Exception as exc:  # noqa: BLE001 - the user's module: any error is theirs
            raise EvaluationError(f"policy {spec!r}: importing {module_name!r} raised "
                                  f"{type(exc).__name__}: {exc}") from None
        finally:
            sys.path.remove(str(Path.cwd()))
    if not hasattr(module, attr):
        raise EvaluationError(f"policy {spec!r}: module {module_name!r} has no {attr!r}")
    return getattr(module, attr)


def is_python_policy(text: str) -> bool:
    """Whether a ``--policy`` value names Python code (MODULE:ATTR) rather than a built-in."""
    kind = text.strip().partition(":")[0]
    return ":" in text and kind not in ("greedy", "random", "constant")


__all__ = ["evaluate_policy", "is_python_policy", "load_policy"]
