"""The MuJoCo engine: the thesis task's scene (``sim.mujoco_scene``) loaded into MuJoCo and
stepped by the compiled loops of ``sim.mujoco_kernels`` (``docs/engines.md``).

``MujocoArm(cfg, draw)`` builds the scene of one config and one perturbation draw (the
folded factors in the scene, the other terms in the packed parameters, as natively) and
offers the calls of the native kernels it replaces, with their arguments: ``rollout`` (the
summary tuple of ``kernels.rollout``), ``learning_step`` and ``regulate`` (the force
hand-over).  ``sim.compiled.CompiledArm`` picks it when ``simulation.engine`` is
``mujoco``, so every caller of the compiled face runs on either engine.

In the engine, MuJoCo's constraints are off: the wall's force is the native law applied
through the ``wall_x``/``wall_y`` actuators and Coulomb friction the native smoothed law
(``docs/engines.md``, "What differs").  ``mujoco_contact=True`` keeps MuJoCo's own contact
with the scene's wall boxes instead (``solref`` = (-k, -b)) and no native wall law: the
comparison of ``docs/engines.md``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from forcerl_cli.config import ExperimentConfig
from forcerl_cli.errors import ConfigError
from forcerl_cli.sim import kernels
from forcerl_cli.sim.mujoco_scene import scene_xml
from forcerl_cli.sim.perturbation import effective_config

INSTALL = "pip install -e '.[mujoco]'"


def import_mujoco():
    """The ``mujoco`` module, or a ``ConfigError`` naming the install."""
    try:
        import mujoco
    except ImportError:
        raise ConfigError(f"simulation.engine = 'mujoco': MuJoCo is not installed: "
                          f"{INSTALL}") from None
    return mujoco


def version() -> str:
    """The installed MuJoCo's version."""
    return str(import_mujoco().__version__)


class MujocoArm:
    """One config (and one perturbation ``draw``) as a MuJoCo model and data, stepped by
    the compiled loops; ``params`` the packed kernel parameters (``kernels.pack``)."""

    def __init__(self, cfg: ExperimentConfig, draw: Any = None, *,
                 params: np.ndarray | None = None, mujoco_contact: bool = False):
        mujoco = import_mujoco()
        from forcerl_cli.sim import mujoco_kernels

        mujoco_kernels.load_library(mujoco)
        mujoco_kernels.announce_if_cold()
        self._mk = mujoco_kernels
        self.p = kernels.pack(cfg, draw) if params is None else params
        eff = effective_config(cfg, draw)
        self.xml = scene_xml(eff, eff.perturbation.wall_tilt.lo)
        self.model = mujoco.MjModel.from_xml_string(self.xml)
        if mujoco_contact:  # MuJoCo's contact as the wall, no native law
            self.model.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_FRICTIONLOSS)
            self.p = self.p.copy()
            self.p[kernels.P_K], self.p[kernels.P_B] = 0.0, 0.0
        else:
            self.model.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_CONSTRAINT)
        self.data = mujoco.MjData(self.model)
        d = self.data
        self.mj = (self.model._address, d._address, d.qpos, d.qvel, d.ctrl,
                   d.actuator_length, d.actuator_velocity, d.qfrc_applied)
        """what the compiled loops get: the addresses and MuJoCo's own arrays, viewed"""

    def rollout(self, p, st, n_substeps, policy, guide, action, actions, lookup_every_substep,
                rng, rec, record, stop_at_success):
        """``kernels.rollout`` on MuJoCo (the same arguments and summary tuple)."""
        return self._mk.rollout(p, st, n_substeps, policy, guide, action, actions,
                                lookup_every_substep, rng, rec, record, stop_at_success,
                                self.mj)

    def learning_step(self, st: np.ndarray, action: int) -> tuple[float, bool, int]:
        """``kernels.learning_step`` on MuJoCo: (reward, success, status)."""
        return self._mk.learning_step(self.p, st, action, self.mj)

    def train_episodes(self, p, Q, visits, guide, rng, first_episode, n_episodes, ep_out,
                       log, trans, n_trans, rk4=None):
        """``kernels.train_episodes`` on MuJoCo (the same arguments and results; ``rk4``
        ignored: the engine steps semi-implicit Euler, the config's only choice for it)."""
        return self._mk.train_episodes(p, Q, visits, guide, rng, first_episode, n_episodes,
                                       ep_out, log, trans, n_trans, self.mj)

    def env_step(self, p, st, action, n_substeps, stop_at_success, ev, obs) -> None:
        """``kernels.env_step`` on MuJoCo (the same arguments and results)."""
        self._mk.env_step(p, st, action, n_substeps, stop_at_success, ev, obs, self.mj)

    def regulate(self, p, st, n_substeps, k0, f_ref, gains, f_meas, rec, record):
        """``kernels.regulate`` on MuJoCo (the same arguments, no sensor noise; the same
        status and substeps simulated)."""
        return self._mk.regulate(p, st, n_substeps, k0, f_ref, gains, f_meas, rec, record,
                                 self.mj)

    def plain_steps(self, st: np.ndarray, n_substeps: int, fcx: float,
                    fcy: float) -> np.ndarray:
        """Plain MuJoCo steps from ``st`` under a constant tool force, no wall law, no
        Python between them (the floor of the engine's cost): (q1, q2, dq1, dq2) after each
        substep, shape (n_substeps, 4)."""
        self._mk.put_state(st, self.mj)
        out = np.empty((n_substeps, 4))
        self._mk.plain_steps(n_substeps, fcx, fcy, self.mj, out)
        return out


class MujocoVector:
    """``n`` copies of one config on MuJoCo for the vector env (``envs.vector``): a model
    and data per copy, stepped by one compiled call (``serial_step``), or by ``threads``
    threads at once, each a slice of the copies in a call that releases the GIL
    (``threaded_step``; ``mj_step`` is safe on distinct data): the same result bit for bit.
    Both take the arguments of ``kernels.env_vector_step`` (each copy's law from its row of
    ``P``)."""

    def __init__(self, cfg: ExperimentConfig, n: int, threads: int = 1):
        self.arms = [MujocoArm(cfg) for _ in range(n)]
        self.mjs = tuple(arm.mj for arm in self.arms)
        self._mk = self.arms[0]._mk
        k = max(1, min(threads, n))
        bounds = [round(i * n / k) for i in range(k + 1)]
        self._slices = [slice(a, b) for a, b in zip(bounds, bounds[1:], strict=False) if b > a]
        self._pool = None

    def serial_step(self, *args: Any) -> int:
        return self._mk.env_vector_step(*args, self.mjs)

    def threaded_step(self, P, st, actions, resetting, n_substeps, t, horizon, bonus,
                      end_on_success, ev, obs, reward, terminated, truncated) -> int:
        if len(self._slices) == 1:
            return self.serial_step(P, st, actions, resetting, n_substeps, t, horizon, bonus,
                                    end_on_success, ev, obs, reward, terminated, truncated)
        bad = kernels._first_bad_action(P, actions, resetting)
        if bad >= 0:  # nothing is stepped, as in one call
            return bad
        if self._pool is None:
            from concurrent.futures import ThreadPoolExecutor

            self._pool = ThreadPoolExecutor(len(self._slices))
        done = [self._pool.submit(
            self._mk.env_vector_step, P[s], st[s], actions[s], resetting[s], n_substeps, t[s],
            horizon, bonus, end_on_success, ev[s], obs[s], reward[s], terminated[s],
            truncated[s], self.mjs[s]) for s in self._slices]
        for f in done:
            f.result()
        return -1
