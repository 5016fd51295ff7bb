"""Compiled (numba) loops that step MuJoCo: the thesis task's substep, learning step and
rollout on the MuJoCo engine, without Python between substeps (``docs/engines.md``).

A substep is MuJoCo's own split step: ``mj_step1`` computes the kinematics at the current
state, so the actuators ``force_x``/``force_y`` (``sim.mujoco_scene``) report the tool's
position as their lengths and its velocity as their velocities; the latch, the success
counter and the wall's force are taken from those, by the native wall law
(``kernels._wall_force``: the one-sided damper of ``docs/model.md``); the commanded force and
the wall's force go into the actuators' controls, so MuJoCo applies tau = J^T (F_ctrl -
F_ext) through its site transmission; ``mj_step2`` then integrates (semi-implicit Euler).
Coulomb friction, where set, is the native smoothed law as a joint force
(``qfrc_applied``), MuJoCo's constraint-based ``frictionloss`` being off in the engine.

``mj_step1`` and ``mj_step2`` are called by name from MuJoCo's shared library (numba's
external functions, resolved when the library is loaded: ``load_library``).  These kernels
inline the native ones; numba keys its cache on the source of this file alone, so these
kernels' cache entries are keyed on this file and ``kernels.py`` together (``_stamped``):
a change in either recompiles them.

Each mirrors a native kernel of ``kernels`` (named in its docstring), the physics apart;
``tests/test_mujoco_engine.py`` checks that they agree.
"""

from __future__ import annotations

import hashlib
import math
import os
from pathlib import Path

import llvmlite.binding
import numpy as np
from numba import njit, types
from numba.core import caching

from forcerl_cli.sim import kernel_cache
from forcerl_cli.sim import kernels as k
from forcerl_cli.sim.layouts import (
    BLOWN_UP,
    N_STATE,
    OK,
    POLICY_CONSTANT,
    POLICY_GUIDE,
    POLICY_RANDOM,
    S_CMD_X,
    S_CMD_Y,
    S_DQ1,
    S_DQ2,
    S_HOLD,
    S_IN_RECESS,
    S_Q1,
    S_Q2,
)
from forcerl_cli.sim.model import COULOMB_SMOOTHING

_loaded: list[str] = []


def _stamped(base: type) -> type:
    """``base``, a numba cache locator, for this file only, its source stamp that of this
    file and ``kernels.py`` together (numba's own stamp is the hash of one file)."""
    here = Path(__file__).resolve()
    native = hashlib.sha256(Path(k.__file__).read_bytes()).digest()

    class Locator(base):  # type: ignore[valid-type, misc]
        def get_source_stamp(self):
            return hashlib.sha256(super().get_source_stamp() + native).digest()

        @classmethod
        def from_function(cls, py_func, py_file):
            if Path(py_file).resolve() != here:
                return None
            return super().from_function(py_func, py_file)

    Locator.__name__ = f"WithKernels{base.__name__}"
    return Locator


if not any(c.__name__.startswith("WithKernels") for c in caching.CacheImpl._locator_classes):
    caching.CacheImpl._locator_classes[:0] = [
        _stamped(caching.UserProvidedCacheLocator), _stamped(caching.InTreeCacheLocator),
        _stamped(caching.UserWideCacheLocator)]


def load_library(mujoco_module) -> str:
    """Make MuJoCo's shared library (beside the ``mujoco`` package) visible to the
    compiled kernels; returns its path."""
    if not _loaded:
        folder = Path(mujoco_module.__file__).parent
        lib = next(iter(sorted(folder.glob("libmujoco.so*"))
                        or sorted(folder.glob("libmujoco*.dylib"))
                        or sorted(folder.glob("mujoco*.dll"))), None)
        if lib is None:
            raise ImportError(f"MuJoCo's shared library is not in {folder}")
        llvmlite.binding.load_library_permanently(str(lib))
        _loaded.append(str(lib))
    return _loaded[0]


NOTICE = ("first run on MuJoCo: compiling the MuJoCo engine's loops into numba's cache, "
          "about 20 s, once (later runs load them in a fraction of a second)")


def announce_if_cold() -> None:
    """``NOTICE`` on stderr (``kernel_cache.tell``), once per process, when no compiled loop
    of this file and the current ``kernels.py`` is cached (their stamp in no index file)."""
    if _announced or os.environ.get("NUMBA_DISABLE_JIT", "0") not in ("", "0"):
        return
    _announced.append(True)
    here = hashlib.sha256(Path(__file__).read_bytes()).digest()
    stamp = hashlib.sha256(here + hashlib.sha256(Path(k.__file__).read_bytes()).digest())
    try:
        indexes = list(kernel_cache.cache_dir().glob("mujoco_kernels.*.nbi"))
        if any(stamp.digest() in index.read_bytes() for index in indexes):
            return
    except OSError:
        pass
    kernel_cache.tell(NOTICE)


_announced: list[bool] = []

_step1 = types.ExternalFunction("mj_step1", types.void(types.intp, types.intp))
_step2 = types.ExternalFunction("mj_step2", types.void(types.intp, types.intp))


@njit(cache=True, inline="always")
def substep(p, st, fcx, fcy, mj):
    """One substep on MuJoCo; mirrors ``kernels.substep`` (semi-implicit Euler).

    ``mj`` = (model address, data address, qpos, qvel, ctrl, actuator_length,
    actuator_velocity, qfrc_applied): the arrays are MuJoCo's own, viewed.  Returns
    (x, y, vx, vy, Fx, Fy) at the substep's start, as MuJoCo's kinematics give them.
    """
    m, d, qpos, qvel, ctrl, alen, avel, qfrc = mj
    _step1(m, d)
    x, y, vx, vy = alen[0], alen[1], avel[0], avel[1]
    in_recess = st[S_IN_RECESS] != 0.0
    u, w = k._to_wall(p, x, y)  # the latch and the counter live in the wall's frame
    if u <= p[k.P_X1]:
        in_recess = False
    elif abs(w) < p[k.P_GAP]:
        in_recess = True
    if in_recess and u > p[k.P_X2] and abs(w) < p[k.P_GAP]:
        st[S_HOLD] += 1.0
    else:
        st[S_HOLD] = 0.0
    fx, fy = k._wall_force(p, x, y, vx, vy, in_recess)
    ctrl[0], ctrl[1], ctrl[2], ctrl[3] = fcx, fcy, -fx, -fy
    if p[k.P_FC1] != 0.0:
        qfrc[0] = -p[k.P_FC1] * math.tanh(qvel[0] / COULOMB_SMOOTHING)
    if p[k.P_FC2] != 0.0:
        qfrc[1] = -p[k.P_FC2] * math.tanh(qvel[1] / COULOMB_SMOOTHING)
    _step2(m, d)
    st[S_Q1], st[S_Q2], st[S_DQ1], st[S_DQ2] = qpos[0], qpos[1], qvel[0], qvel[1]
    st[S_IN_RECESS] = 1.0 if in_recess else 0.0
    return x, y, vx, vy, fx, fy


@njit(cache=True)
def put_state(st, mj):
    """MuJoCo's state set from ``st`` (``layouts.STATE``): q, dq, the controls cleared."""
    qpos, qvel, ctrl, qfrc = mj[2], mj[3], mj[4], mj[7]
    qpos[0], qpos[1], qvel[0], qvel[1] = st[S_Q1], st[S_Q2], st[S_DQ1], st[S_DQ2]
    ctrl[:] = 0.0
    qfrc[:] = 0.0


@njit(cache=True)
def learning_step(p, st, action, mj):
    """Hold ``action`` for one step duration on MuJoCo; mirrors ``kernels.learning_step``.
    Returns (reward, success, status)."""
    put_state(st, mj)
    fcx, fcy = k._command(p, action)
    n = int(p[k.P_NSUB])
    hold = p[k.P_HOLD]
    reward = -np.inf
    success = False
    ux, uy, n_delay = k._start_command(p, st, fcx, fcy)
    for j in range(n):
        if j == n_delay:
            ux, uy = fcx, fcy
        x, _, _, _, _, _ = substep(p, st, ux, uy, mj)
        if j > 0 and x > reward:
            reward = x
        if st[S_HOLD] > hold:
            success = True
        if k._blown_up(p, st):
            return reward, success, BLOWN_UP
    x, _, _, _, _, _, _, _, _, _ = k._kin(p, st[S_Q1], st[S_Q2])
    if x > reward:
        reward = x
    return reward, success, OK


@njit(cache=True)
def rollout(p, st, n_substeps, policy, guide, const_action, actions, lookup_every_substep,
            rng, rec, record, stop_at_success, mj):
    """``n_substeps`` on MuJoCo under a policy; mirrors ``kernels.rollout`` (the same
    arguments, MuJoCo's ``mj`` last; the same summary tuple)."""
    put_state(st, mj)
    nsub = int(p[k.P_NSUB])
    n_act = int(p[k.P_NACT])
    m = (p[k.P_NACT] - 1.0) / 2.0
    hold = p[k.P_HOLD]
    dt = p[k.P_DT]
    first_contact, recess, success_at = -1, -1, -1
    peak, last, stage1 = 0.0, 0.0, 0
    a = 0
    fcx, fcy = 0.0, 0.0
    tmp = np.zeros(4)
    n_delay = int(p[k.P_DELAY])
    line = np.zeros((max(n_delay, 1), 2))
    if n_delay > 0 and st.shape[0] >= N_STATE:
        line[:, 0], line[:, 1] = st[S_CMD_X], st[S_CMD_Y]
    for j in range(n_substeps):
        if j % nsub == 0 or lookup_every_substep:
            if policy == POLICY_GUIDE:
                a = guide[k.measured_state_index(p, st, rng, tmp)]
            elif policy == POLICY_RANDOM:
                if j % nsub == 0:
                    a = min(int(rng.random() * n_act), n_act - 1)
            elif policy == POLICY_CONSTANT:
                a = const_action
            else:  # POLICY_SEQUENCE
                a = actions[min(j // nsub, actions.shape[0] - 1)]
            theta = (a - m) * math.pi / m + p[k.P_FDIR]
            fcx, fcy = p[k.P_FORCE] * math.cos(theta), p[k.P_FORCE] * math.sin(theta)
        ux, uy = fcx, fcy
        if n_delay > 0:
            i = j % n_delay
            ux, uy = line[i, 0], line[i, 1]
            line[i, 0], line[i, 1] = fcx, fcy
        if st.shape[0] >= N_STATE:
            st[S_CMD_X], st[S_CMD_Y] = fcx, fcy
        q1, q2, dq1, dq2 = st[S_Q1], st[S_Q2], st[S_DQ1], st[S_DQ2]
        x, y, vx, vy, fx, fy = substep(p, st, ux, uy, mj)
        f = math.sqrt(fx * fx + fy * fy)
        first_contact, stage1, peak, recess = k._contact_events(
            st, j, f, first_contact, stage1, peak, recess)
        last = f
        if st[S_HOLD] > hold and success_at < 0:
            success_at = j
        if record:
            k._record_row(rec[j], j * dt, q1, q2, dq1, dq2, x, y, vx, vy, fx, fy, ux, uy, a,
                          st)
        if k._blown_up(p, st):
            return (BLOWN_UP, first_contact, recess, success_at, peak, last, stage1, j + 1)
        if stop_at_success and success_at == j:
            return (OK, first_contact, recess, success_at, peak, last, stage1, j + 1)
    return (OK, first_contact, recess, success_at, peak, last, stage1, n_substeps)


@njit(cache=True)
def regulate(p, st, n_substeps, k0, f_ref, gains, f_meas, rec, record, mj):
    """Force hand-over on MuJoCo; mirrors ``kernels.regulate`` (the same arguments without
    the sensor noise, MuJoCo's ``mj`` last; the same status and substeps simulated).  The
    damping terms take the tool's velocity from the kinematics of ``st`` before the substep,
    as natively; the measured force is the wall's force of the substep before."""
    put_state(st, mj)
    dt = p[k.P_DT]
    integral = 0.0
    for j in range(n_substeps):
        q1, q2, dq1, dq2 = st[S_Q1], st[S_Q2], st[S_DQ1], st[S_DQ2]
        ux, uy, integral = k._regulator_command(p, st, f_ref, gains, f_meas, integral)
        x, y, vx, vy, fx, fy = substep(p, st, ux, uy, mj)
        f_meas = fx
        if record:
            k._record_row(rec[j], (k0 + j) * dt, q1, q2, dq1, dq2, x, y, vx, vy, fx, fy, ux,
                          uy, -1.0, st)
        if k._blown_up(p, st):
            return BLOWN_UP, j + 1
    return OK, n_substeps


@njit(cache=True)
def plain_steps(n_substeps, fcx, fcy, mj, out):
    """``n_substeps`` of plain ``mj_step1``/``mj_step2`` with a constant tool force and no
    wall law (the floor of the engine's cost, ``benchmarks/bench_engines.py``): ``out[j]``
    = (q1, q2, dq1, dq2) after substep j."""
    m, d, qpos, qvel, ctrl = mj[0], mj[1], mj[2], mj[3], mj[4]
    for j in range(n_substeps):
        _step1(m, d)
        ctrl[0], ctrl[1] = fcx, fcy
        _step2(m, d)
        out[j, 0], out[j, 1], out[j, 2], out[j, 3] = qpos[0], qpos[1], qvel[0], qvel[1]


@njit(cache=True)
def train_episodes(p, Q, visits, guide, rng, first_episode, n_episodes, ep_out, log, trans,
                   n_trans, mj):
    """``n_episodes`` training episodes on MuJoCo; mirrors ``kernels.train_episodes`` draw
    for draw (the same arguments, MuJoCo's ``mj`` in place of the integrator; the same
    results), each step ``learning_step`` on MuJoCo."""
    replay = p[k.P_REPLAY] > 0.0
    steps = int(p[k.P_STEPS])
    n_act = int(p[k.P_NACT])
    nsub = int(p[k.P_NSUB])
    st = np.zeros(N_STATE)
    tmp = np.zeros(4)
    substeps = 0
    for i in range(n_episodes):
        ep = first_episode + i
        eps = p[k.P_EPS0]
        if p[k.P_EPS_DECAY] > 0.0:
            eps = max(p[k.P_EPS_MIN], p[k.P_EPS0] - p[k.P_EPS_DECAY] * ep)
        k.sample_start(p, rng, st)
        s = k.measured_state_index(p, st, rng, tmp)
        total = 0.0
        done_steps = 0
        succeeded = False
        for t in range(steps):
            row = log[i * steps + t]
            row[k.L_Q1], row[k.L_Q2] = st[S_Q1], st[S_Q2]
            row[k.L_DQ1], row[k.L_DQ2] = st[S_DQ1], st[S_DQ2]
            explore = rng.random() <= eps  # then the action draw, as natively
            a = (min(int(rng.random() * n_act), n_act - 1) if explore
                 else k._exploit(p, Q, visits, guide, s))
            r, success, status = learning_step(p, st, a, mj)
            substeps += nsub
            if status != OK:
                return status, i, substeps, n_trans
            s_next = k.measured_state_index(p, st, rng, tmp)
            r_learn = r + p[k.P_BONUS] if success else r
            updated, done = k.q_update(p, Q, visits, guide, s, a, r_learn, s_next, success)
            if replay and updated:
                k._store_transition(trans[n_trans], s, a, r_learn, s_next, done)
                n_trans += 1
            k._log_step(p, row, st, ep, t, s, a, r, Q[s, a], success)
            total += r
            done_steps += 1
            s = s_next
            if success:
                succeeded = True
            if done:
                break
        k._episode_row(ep_out[i], total, done_steps, succeeded, eps)
    return OK, n_episodes, substeps, n_trans


@njit(cache=True)
def env_step(p, st, action, n_substeps, stop_at_success, ev, obs, mj):
    """One env step on MuJoCo; mirrors ``kernels.env_step`` (the same arguments, MuJoCo's
    ``mj`` last; the same events ``ev`` and observation ``obs``)."""
    put_state(st, mj)
    fcx, fcy = k._command(p, action)
    hold = p[k.P_HOLD]
    reward = -np.inf
    success = False
    status = OK
    contact_k, recess_k, success_k = -1, -1, -1
    f_success, peak, last, stage1 = 0.0, 0.0, 0.0, 0
    n = 0
    ux, uy, n_delay = k._start_command(p, st, fcx, fcy)
    for j in range(n_substeps):
        if j == n_delay:
            ux, uy = fcx, fcy
        x, _, _, _, fx, fy = substep(p, st, ux, uy, mj)
        n = j + 1
        if j > 0 and x > reward:
            reward = x
        last = math.sqrt(fx * fx + fy * fy)
        contact_k, stage1, peak, recess_k = k._contact_events(st, j, last, contact_k, stage1,
                                                              peak, recess_k)
        if st[S_HOLD] > hold:
            success = True
            if success_k < 0:
                success_k = j
                f_success = fx
        if k._blown_up(p, st):
            status = BLOWN_UP
            break
        if stop_at_success and success:
            break
    if status == OK:
        x, _, _, _, _, _, _, _, _, _ = k._kin(p, st[S_Q1], st[S_Q2])
        if x > reward:
            reward = x
    ev[k.EV_REWARD], ev[k.EV_STATUS], ev[k.EV_NSIM] = reward, status, n
    ev[k.EV_SUCCESS] = 1.0 if success else 0.0
    ev[k.EV_CONTACT_K], ev[k.EV_RECESS_K], ev[k.EV_SUCCESS_K] = contact_k, recess_k, success_k
    ev[k.EV_F_SUCCESS], ev[k.EV_PEAK], ev[k.EV_LAST] = f_success, peak, last
    ev[k.EV_STAGE1] = stage1
    k.env_observe(p, st, ev, obs)


@njit(cache=True)
def _vector_copy(p, st, action, resetting, n_substeps, t, i, horizon, bonus, end_on_success,
                 e, obs, reward, terminated, truncated, mj):
    # mirrors: kernels._vector_copy (copy i of the vector env's step) on copy i's MuJoCo data
    if resetting:
        k.env_observe(p, st, e, obs)
        e[k.EV_SUCCESS], e[k.EV_STATUS] = 0.0, OK
        t[i] = 0
        reward[i], terminated[i], truncated[i] = 0.0, False, False
        return
    x0, y0 = e[k.EV_X], e[k.EV_Y]  # the tool before the step (its last observation)
    env_step(p, st, action, n_substeps, False, e, obs, mj)
    t[i] += 1
    success = e[k.EV_SUCCESS] != 0.0
    reward[i] = k._step_reward(p, x0, y0, e, bonus, end_on_success)
    terminated[i] = e[k.EV_STATUS] != OK or (success and end_on_success)
    truncated[i] = t[i] >= horizon


@njit(cache=True, nogil=True)
def env_vector_step(P, st, actions, resetting, n_substeps, t, horizon, bonus, end_on_success,
                    ev, obs, reward, terminated, truncated, mjs):
    """The vector env's step on MuJoCo, copy after copy; mirrors ``kernels.env_vector_step``
    (the same arguments, ``mjs[i]`` copy i's MuJoCo data last).  It releases the GIL, so
    that threads may step slices of the copies at once (``mujoco_engine.MujocoVector``)."""
    bad = k._first_bad_action(P, actions, resetting)
    if bad >= 0:
        return bad
    for i in range(st.shape[0]):
        _vector_copy(P[i], st[i], actions[i], resetting[i], n_substeps, t, i, horizon, bonus,
                     end_on_success, ev[i], obs[i], reward, terminated, truncated, mjs[i])
    return -1

