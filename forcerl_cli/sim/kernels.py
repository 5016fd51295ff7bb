"""Compiled kernels (numba): the fused, scalar form of model, contact, simulation and learning.

This is the only module that imports numba.  Each kernel mirrors a readable reference
(named in its comment) and is tested against it.  Kernels assume valid input: the public
functions in ``learning`` and ``evaluation`` validate first.

Parameters travel in one packed float64 array (``pack``) indexed by the ``P_*`` constants;
every array a kernel fills or reads follows a field table of ``layouts`` (``L_*``, ``R_*``,
``T_*``, ``EO_*``, ``EV_*``, ``O_*``, ``S_*``, ``G_*``), whose int constants numba compiles in.
Outside ``sim/`` the kernels are called through ``sim.compiled`` (named arguments, named
results), the envs and the training loop of ``rl.learning``.
``@njit(cache=True)`` and no fastmath, so results are bit-reproducible on one machine.
"""

from __future__ import annotations

import math
import sys

import numba
import numba.core.event
import numpy as np
from numba import njit

from forcerl_cli.config import ExperimentConfig
from forcerl_cli.config.sections import REWARD_STEP_COST, REWARDS
from forcerl_cli.errors import SimulationError
from forcerl_cli.sim.contact import WALL_SLIP
from forcerl_cli.sim.layouts import (  # noqa: F401 (EV_*, O_* are used by the envs too)
    BLOWN_UP,
    C_EPSILON,
    C_PREV_STATE,
    C_REWARD_SUM,
    C_STATE,
    C_STEPS,
    C_SUCCEEDED,
    EO_EPSILON,
    EO_MEAN_REWARD,
    EO_STEPS,
    EO_SUCCESS,
    EV_CONTACT_K,
    EV_F_SUCCESS,
    EV_FX,
    EV_FY,
    EV_LAST,
    EV_LATCH,
    EV_NSIM,
    EV_PEAK,
    EV_RECESS_K,
    EV_REWARD,
    EV_STAGE1,
    EV_STATE,
    EV_STATUS,
    EV_SUCCESS,
    EV_SUCCESS_K,
    EV_VX,
    EV_VY,
    EV_X,
    EV_Y,
    G_DAMPING,
    G_FORCE_LIMIT,
    G_KI,
    G_KP,
    G_TANGENTIAL_DAMPING,
    L_ACTION,
    L_DQ1,
    L_DQ2,
    L_EPISODE,
    L_Q1,
    L_Q2,
    L_QVALUE,
    L_REWARD,
    L_STATE,
    L_STEP,
    L_SUCCESS,
    L_X,
    L_Y,
    LR_CODES,
    LR_COUNT,
    LR_MEAN,
    N_EV,
    N_OBS,
    N_STATE,
    O_COS1,
    O_COS2,
    O_DQ1,
    O_DQ2,
    O_FX,
    O_FY,
    O_LATCH,
    O_SIN1,
    O_SIN2,
    O_VX,
    O_VY,
    O_X,
    O_Y,
    OK,
    POLICY_CONSTANT,
    POLICY_GUIDE,
    POLICY_RANDOM,
    R_ACTION,
    R_DQ1,
    R_DQ2,
    R_FCX,
    R_FCY,
    R_FX,
    R_FY,
    R_HOLD,
    R_IN_RECESS,
    R_Q1,
    R_Q2,
    R_T,
    R_VX,
    R_VY,
    R_X,
    R_Y,
    S_CMD_X,
    S_CMD_Y,
    S_DQ1,
    S_DQ2,
    S_HOLD,
    S_IN_RECESS,
    S_Q1,
    S_Q2,
    T_A,
    T_DONE,
    T_R,
    T_S,
    T_S2,
    TERMINAL_ABSORB,
    TERMINAL_CODES,
    TERMINAL_CONTINUE,
    TERMINAL_SKIP,
    TERMINAL_TERMINAL,
)
from forcerl_cli.sim.model import COULOMB_SMOOTHING
from forcerl_cli.sim.perturbation import Draw, delay_substeps, effective_config
from forcerl_cli.sim.sharing import (
    SOURCE_DIGEST,
    await_step,
    claim,
    finished,
    open_step,
    wait_all,
)

MAX_START_TRIES = 1_000_000
"""draws of ``sample_start`` before it gives up (validation asks for a start region that
takes at most ~10^4 draws: ``config.start_region_problem``)"""

SHARING_SOURCE = SOURCE_DIGEST
"""``sim.sharing``'s digest: its claiming functions are compiled into ``env_vector_step_shared``"""

COMPILED_IN = "e1bf11928cd5449a"
"""Digest of every constant numba compiles into these kernels: the upper-case names of this
module, its own and those it imports from ``layouts``, ``contact`` and ``model``.  numba keys
its on-disk cache on the bytes of this file alone, so a constant changed in another module
would leave stale kernels in the cache; instead this module refuses to import until the line
above is updated to the new ``compiled_in_digest()``, and that edit of this file is what makes
numba discard every cached kernel (``docs/speed.md``)."""


def _load_numba_without_blas_check() -> None:
    """Import numba's array-math registry with scipy's BLAS check failing at once.

    numba's first compile or cache load imports ``scipy.linalg`` (0.25-0.3 s here, in every
    process, when scipy is installed) only to learn whether ``np.dot`` and ``np.linalg`` can
    call BLAS.  No kernel uses them, so while the registry loads, a scipy not yet imported
    reads as absent; it imports normally afterwards.
    """
    blocked = next((m for m in ("scipy", "scipy.linalg") if m not in sys.modules), None)
    if blocked is None:
        return
    sys.modules[blocked] = None  # type: ignore[assignment]  (import raises ImportError)
    try:
        import numba.np.arraymath  # noqa: F401
    finally:
        if sys.modules.get(blocked, 0) is None:
            del sys.modules[blocked]


_load_numba_without_blas_check()

# -- packed parameter layout -------------------------------------------------------------
(P_L1, P_L2, P_LC1, P_LC2, P_M1, P_M2, P_D11C, P_D12C, P_D22, P_H, P_B1, P_B2, P_FC1, P_FC2,
 P_G1A, P_G2A, P_X1, P_GAP, P_X2, P_K, P_B, P_SIDE, P_FORCE, P_NACT, P_DT, P_RK4, P_NSUB,
 P_HOLD, P_VMAX_SIM, P_NBINS, P_NV, P_VLIM, P_START_XMIN, P_STEPS, P_ALPHA, P_LR_MODE,
 P_GAMMA, P_TERMINAL, P_EPS0, P_EPS_DECAY, P_EPS_MIN, P_TOOL_STATE, P_TOOL_W, P_TOOL_X0,
 P_TOOL_Y0, P_BONUS, P_REPLAY) = range(47)
# perturbation terms (docs/perturbations.md); all 0 when off
(P_TILT_ON, P_TILT_C, P_TILT_S, P_MU, P_FDIR, P_DELAY, P_SENSE, P_QN, P_DQN, P_QQ, P_DQQ,
 P_FN, P_FQ) = range(47, 60)
# the env's reward (``learning.reward``: code REWARDS.index, and its step cost [m])
P_REWARD, P_STEP_COST = 60, 61
P_GREEDY_MIN = 62  # learning.greedy_min_visits
P_CREDIT_HOLD = 63  # learning.success_credit: 1 = hold_start
P_GREEDY_LCB = 64  # learning.greedy_confidence
N_PARAMS = 65
FURTHEST_X, SPARSE, PROGRESS = (float(REWARDS.index(r)) for r in REWARDS)
"""the codes of ``learning.reward`` in ``p[P_REWARD]``"""


def pack(cfg: ExperimentConfig, draw: Draw | None = None) -> np.ndarray:
    """All kernel parameters of ``cfg`` in one float64 array (derived constants included).

    ``draw`` is one sample of the perturbation factors (default: their fixed values, ranges
    at nominal); see ``perturbation.effective_config``.
    """
    cfg = effective_config(cfg, draw)
    a, w, c, s, lr, ep = cfg.arm, cfg.wall, cfg.control, cfg.simulation, cfg.learning, cfg.episodes
    p = np.zeros(N_PARAMS)
    p[P_L1], p[P_L2], p[P_LC1], p[P_LC2], p[P_M1], p[P_M2] = a.l1, a.l2, a.lc1, a.lc2, a.m1, a.m2
    # D11 = D11C + 2 m2 l1 lc2 cos q2, D12 = D12C + m2 l1 lc2 cos q2, D22 constant
    p[P_D11C] = a.m1 * a.lc1**2 + a.m2 * (a.l1**2 + a.lc2**2) + a.I1 + a.I2 + a.J1
    p[P_D12C] = a.m2 * a.lc2**2 + a.I2
    p[P_D22] = a.m2 * a.lc2**2 + a.I2 + a.J2
    p[P_H] = a.m2 * a.l1 * a.lc2
    p[P_B1], p[P_B2], p[P_FC1], p[P_FC2] = a.B1, a.B2, a.Fc1, a.Fc2
    p[P_G1A] = (a.m1 * a.lc1 + a.m2 * a.l1) * a.gravity
    p[P_G2A] = a.m2 * a.lc2 * a.gravity
    p[P_X1], p[P_GAP], p[P_X2] = w.x1, w.gap_half, w.x2
    p[P_K], p[P_B], p[P_SIDE] = w.stiffness, w.damping, float(w.side_walls)
    p[P_FORCE], p[P_NACT] = c.force, c.n_actions
    p[P_DT], p[P_RK4], p[P_NSUB] = s.dt, float(s.integrator == "rk4"), s.substeps_per_step
    p[P_HOLD], p[P_VMAX_SIM] = s.hold_substeps, s.max_joint_speed
    p[P_NBINS], p[P_NV], p[P_VLIM] = cfg.position_bins, lr.velocity_bins, lr.velocity_limit
    p[P_TOOL_STATE], p[P_TOOL_W] = float(lr.state == "tool_position"), lr.tool_bin_width
    if lr.state == "tool_position":
        p[P_TOOL_X0], p[P_TOOL_Y0] = cfg.tool_grid_origin
    p[P_BONUS], p[P_REPLAY] = lr.success_bonus, lr.replay_sweeps
    p[P_GREEDY_MIN], p[P_GREEDY_LCB] = lr.greedy_min_visits, lr.greedy_confidence
    p[P_CREDIT_HOLD] = float(lr.success_credit == "hold_start")
    p[P_START_XMIN], p[P_STEPS] = ep.start_x_min, ep.steps
    p[P_ALPHA], p[P_LR_MODE], p[P_GAMMA] = lr.alpha, LR_CODES[lr.learning_rate], lr.gamma
    p[P_TERMINAL] = TERMINAL_CODES[lr.terminal]
    p[P_REWARD], p[P_STEP_COST] = REWARDS.index(lr.reward), REWARD_STEP_COST
    p[P_EPS0], p[P_EPS_DECAY], p[P_EPS_MIN] = lr.epsilon, lr.epsilon_decay, lr.epsilon_min
    pt = cfg.perturbation
    tilt = math.radians(pt.wall_tilt.lo)
    p[P_TILT_ON], p[P_TILT_C], p[P_TILT_S] = float(tilt != 0.0), math.cos(tilt), math.sin(tilt)
    p[P_MU], p[P_FDIR] = pt.wall_friction.lo, math.radians(pt.force_angle_error.lo)
    p[P_DELAY] = delay_substeps(pt.delay.lo, s.dt)
    p[P_QN], p[P_DQN] = pt.angle_noise.lo, pt.velocity_noise.lo
    p[P_QQ], p[P_DQQ] = pt.angle_quantum.lo, pt.velocity_quantum.lo
    p[P_FN], p[P_FQ] = pt.force_noise.lo, pt.force_quantum.lo
    p[P_SENSE] = float(p[P_QN] > 0 or p[P_DQN] > 0 or p[P_QQ] > 0 or p[P_DQQ] > 0)
    return p


# -- physics -------------------------------------------------------------------------------
@njit(cache=True, inline="always")
def _face(k, b, d, v_n):
    # mirrors: contact.face_force
    if d <= 0.0:
        return 0.0
    if v_n > 0.0:
        return k * d + b * v_n
    return k * d


@njit(cache=True, inline="always")
def _wall_force_untilted(p, x, y, vx, vy, in_recess):
    # mirrors: contact.wall_force (tilt 0); written with one copy of each face so that the
    # kernels inlining it compile faster (the same operations, bit for bit)
    k, b, mu = p[P_K], p[P_B], p[P_MU]
    fx = _face(k, b, x - (p[P_X2] if in_recess else p[P_X1]), vx)
    fy = 0.0
    if mu > 0.0 and fx > 0.0:
        fy = mu * fx * math.tanh(vy / WALL_SLIP)
    if in_recess and p[P_SIDE] != 0.0:
        side = 1.0 if y >= 0.0 else -1.0
        fn = _face(k, b, abs(y) - p[P_GAP], side * vy)
        fy += side * fn
        if mu > 0.0 and fn > 0.0:
            fx += mu * fn * math.tanh(vx / WALL_SLIP)
    return fx, fy


@njit(cache=True, inline="always")
def _to_wall(p, x, y):
    # mirrors: contact.to_wall_frame
    if p[P_TILT_ON] == 0.0:
        return x, y
    c, s, dx = p[P_TILT_C], p[P_TILT_S], x - p[P_X1]
    return p[P_X1] + c * dx + s * y, -s * dx + c * y


@njit(cache=True, inline="always")
def _wall_force(p, x, y, vx, vy, in_recess):
    # mirrors: contact.wall_force (one inlined copy of the untilted force, for compile time)
    tilted = p[P_TILT_ON] != 0.0
    c, s = p[P_TILT_C], p[P_TILT_S]
    u, w, vu, vw = x, y, vx, vy
    if tilted:
        u, w = _to_wall(p, x, y)
        vu, vw = c * vx + s * vy, -s * vx + c * vy
    fu, fw = _wall_force_untilted(p, u, w, vu, vw, in_recess)
    if not tilted:
        return fu, fw
    return c * fu - s * fw, s * fu + c * fw


@njit(cache=True, inline="always")
def _kin(p, q1, q2):
    # mirrors: model.forward_kinematics and model.jacobian (fused)
    s1, c1, s2, c2 = math.sin(q1), math.cos(q1), math.sin(q2), math.cos(q2)
    s12 = s1 * c2 + c1 * s2
    c12 = c1 * c2 - s1 * s2
    l1, l2 = p[P_L1], p[P_L2]
    x = l1 * c1 + l2 * c12
    y = l1 * s1 + l2 * s12
    return x, y, -l1 * s1 - l2 * s12, -l2 * s12, x, l2 * c12, s2, c2, c1, c12


@njit(cache=True, inline="always")
def _ddq(p, dq1, dq2, ux, uy, J11, J12, J21, J22, s2, c2, c1, c12):
    # mirrors: model.forward_dynamics with tau = J^T (ux, uy), (ux, uy) = F_ctrl - F_ext
    tau1 = J11 * ux + J21 * uy
    tau2 = J12 * ux + J22 * uy
    hc = p[P_H] * c2
    d11 = p[P_D11C] + 2.0 * hc
    d12 = p[P_D12C] + hc
    d22 = p[P_D22]
    h = -p[P_H] * s2
    # C dq with C = [[h dq2, h (dq1 + dq2)], [-h dq1, 0]]
    cdq1 = h * dq2 * dq1 + h * (dq1 + dq2) * dq2
    cdq2 = -h * dq1 * dq1
    fr1 = p[P_B1] * dq1
    fr2 = p[P_B2] * dq2
    if p[P_FC1] != 0.0:  # Coulomb friction; skipping 0 * tanh keeps every bit (x + 0 = x)
        fr1 += p[P_FC1] * math.tanh(dq1 / COULOMB_SMOOTHING)
    if p[P_FC2] != 0.0:
        fr2 += p[P_FC2] * math.tanh(dq2 / COULOMB_SMOOTHING)
    g2 = p[P_G2A] * c12
    g1 = p[P_G1A] * c1 + g2
    r1 = tau1 - cdq1 - fr1 - g1
    r2 = tau2 - cdq2 - fr2 - g2
    det = d11 * d22 - d12 * d12
    return (d22 * r1 - d12 * r2) / det, (d11 * r2 - d12 * r1) / det


@njit(cache=True)
def _accel(p, q1, q2, dq1, dq2, fcx, fcy, in_recess):
    # mirrors: simulation.accel
    x, y, J11, J12, J21, J22, s2, c2, c1, c12 = _kin(p, q1, q2)
    vx = J11 * dq1 + J12 * dq2
    vy = J21 * dq1 + J22 * dq2
    fx, fy = _wall_force(p, x, y, vx, vy, in_recess)
    return _ddq(p, dq1, dq2, fcx - fx, fcy - fy, J11, J12, J21, J22, s2, c2, c1, c12)


@njit(cache=True)
def _rk4(p, st, q1, q2, dq1, dq2, fcx, fcy, in_recess):
    # the RK4 branch of ``substep`` (latch held over the substep), a function of its own so
    # that the kernels calling ``substep`` compile it once, not inlined into each of them
    dt = p[P_DT]
    h = 0.5 * dt
    k1a, k1b = _accel(p, q1, q2, dq1, dq2, fcx, fcy, in_recess)
    k2qa, k2qb = dq1 + h * k1a, dq2 + h * k1b
    k2a, k2b = _accel(p, q1 + h * dq1, q2 + h * dq2, k2qa, k2qb, fcx, fcy, in_recess)
    k3qa, k3qb = dq1 + h * k2a, dq2 + h * k2b
    k3a, k3b = _accel(p, q1 + h * k2qa, q2 + h * k2qb, k3qa, k3qb, fcx, fcy, in_recess)
    k4qa, k4qb = dq1 + dt * k3a, dq2 + dt * k3b
    k4a, k4b = _accel(p, q1 + dt * k3qa, q2 + dt * k3qb, k4qa, k4qb, fcx, fcy, in_recess)
    st[S_Q1] = q1 + dt / 6.0 * (dq1 + 2.0 * k2qa + 2.0 * k3qa + k4qa)
    st[S_Q2] = q2 + dt / 6.0 * (dq2 + 2.0 * k2qb + 2.0 * k3qb + k4qb)
    st[S_DQ1] = dq1 + dt / 6.0 * (k1a + 2.0 * k2a + 2.0 * k3a + k4a)
    st[S_DQ2] = dq2 + dt / 6.0 * (k1b + 2.0 * k2b + 2.0 * k3b + k4b)


@njit(cache=True, inline="always")
def substep(p, st, fcx, fcy, rk4):
    """One substep in place on ``st`` = [q1, q2, dq1, dq2, in_recess, hold].

    mirrors: simulation.reference_substep.  Returns (x, y, vx, vy, Fx, Fy) at its start.
    ``rk4`` picks the integrator: True for RK4, False for semi-implicit Euler, or None for
    semi-implicit Euler with the RK4 branch compiled out (numba drops a branch on ``is
    None`` of a None argument before compiling it), which is how the training kernels get
    it from ``integrator_arg``: an Euler run never compiles ``_rk4``.
    """
    q1, q2, dq1, dq2 = st[S_Q1], st[S_Q2], st[S_DQ1], st[S_DQ2]
    x, y, J11, J12, J21, J22, s2, c2, c1, c12 = _kin(p, q1, q2)
    in_recess = st[S_IN_RECESS] != 0.0
    u, w = _to_wall(p, x, y)  # the latch and the counter live in the wall's frame
    if u <= p[P_X1]:
        in_recess = False
    elif abs(w) < p[P_GAP]:
        in_recess = True
    if in_recess and u > p[P_X2] and abs(w) < p[P_GAP]:
        st[S_HOLD] += 1.0
    else:
        st[S_HOLD] = 0.0
    vx = J11 * dq1 + J12 * dq2
    vy = J21 * dq1 + J22 * dq2
    fx, fy = _wall_force(p, x, y, vx, vy, in_recess)
    dt = p[P_DT]
    if rk4 is None or not rk4:
        a1, a2 = _ddq(p, dq1, dq2, fcx - fx, fcy - fy, J11, J12, J21, J22, s2, c2, c1, c12)
        ndq1 = dq1 + dt * a1
        ndq2 = dq2 + dt * a2
        st[S_Q1] = q1 + dt * ndq1
        st[S_Q2] = q2 + dt * ndq2
        st[S_DQ1] = ndq1
        st[S_DQ2] = ndq2
    else:
        _rk4(p, st, q1, q2, dq1, dq2, fcx, fcy, in_recess)
    st[S_IN_RECESS] = 1.0 if in_recess else 0.0
    return x, y, vx, vy, fx, fy


@njit(cache=True, inline="always")
def _check_integrator(p, rk4):
    # the integrator argument must say what the packed parameters say (integrator_arg)
    if rk4 is None:
        if p[P_RK4] != 0.0:
            raise ValueError("rk4 = None for an RK4 experiment: pass integrator_arg(p)")
    elif rk4 != (p[P_RK4] != 0.0):
        raise ValueError("rk4 disagrees with the packed integrator: pass integrator_arg(p)")


@njit(cache=True, inline="always")
def _blown_up(p, st):
    vmax = p[P_VMAX_SIM]
    return not (abs(st[S_DQ1]) <= vmax and abs(st[S_DQ2]) <= vmax and math.isfinite(st[S_Q1])
                and math.isfinite(st[S_Q2]))


@njit(cache=True, inline="always")
def _command(p, action):
    # mirrors: actions.action_force (with the packed direction error)
    m = (p[P_NACT] - 1.0) / 2.0
    theta = (action - m) * math.pi / m + p[P_FDIR]
    return p[P_FORCE] * math.cos(theta), p[P_FORCE] * math.sin(theta)


@njit(cache=True, inline="always")
def _contact_events(st, k, f, first_contact, stage1, peak, recess):
    # the events of substep k with contact force |F| = f: first contact, stage 1 pressed
    # (contact outside the recess), peak |F|, recess entered; returns them updated
    if f > 0.0:
        if first_contact < 0:
            first_contact = k
        if st[S_IN_RECESS] == 0.0:
            stage1 = 1
    if f > peak:
        peak = f
    if st[S_IN_RECESS] != 0.0 and recess < 0:
        recess = k
    return first_contact, stage1, peak, recess


@njit(cache=True, inline="always")
def _record_row(r, t, q1, q2, dq1, dq2, x, y, vx, vy, fx, fy, ux, uy, a, st):
    # one ``layouts.RECORD`` row: the state at the substep's start, the forces during it,
    # the latch and counter after it
    r[R_T], r[R_Q1], r[R_Q2], r[R_DQ1], r[R_DQ2] = t, q1, q2, dq1, dq2
    r[R_X], r[R_Y], r[R_VX], r[R_VY], r[R_FX], r[R_FY] = x, y, vx, vy, fx, fy
    r[R_FCX], r[R_FCY], r[R_ACTION] = ux, uy, a
    r[R_IN_RECESS], r[R_HOLD] = st[S_IN_RECESS], st[S_HOLD]


@njit(cache=True, inline="always")
def _start_command(p, st, fcx, fcy):
    """The command delay line (docs/perturbations.md): the previous command (st[S_CMD_*])
    holds for the first n_delay substeps of a step, and the new one is stored for the next.
    Returns (ux, uy, n_delay): the force to apply from the first substep on."""
    n_delay = int(p[P_DELAY])
    if n_delay > 0 and st.shape[0] < N_STATE:
        raise ValueError("a command delay needs a state of length N_STATE")
    ux, uy = fcx, fcy
    if n_delay > 0:
        ux, uy = st[S_CMD_X], st[S_CMD_Y]
    if st.shape[0] >= N_STATE:
        st[S_CMD_X], st[S_CMD_Y] = fcx, fcy
    return ux, uy, n_delay


@njit(cache=True)
def learning_step(p, st, action, rk4):
    """Hold ``action`` for one step duration.  mirrors: simulation.reference_step.

    ``rk4``: ``integrator_arg(p)`` (see ``substep``).  Returns (reward, success, status).
    """
    fcx, fcy = _command(p, action)
    n = int(p[P_NSUB])
    hold = p[P_HOLD]
    reward = -np.inf
    success = False
    ux, uy, n_delay = _start_command(p, st, fcx, fcy)
    for k in range(n):
        if k == n_delay:
            ux, uy = fcx, fcy
        x, _, _, _, _, _ = substep(p, st, ux, uy, rk4)
        if k > 0 and x > reward:
            reward = x
        if st[S_HOLD] > hold:
            success = True
        if _blown_up(p, st):
            return reward, success, BLOWN_UP
    x, _, _, _, _, _, _, _, _, _ = _kin(p, st[S_Q1], st[S_Q2])
    if x > reward:
        reward = x
    return reward, success, OK


# -- task ------------------------------------------------------------------------------------
@njit(cache=True, inline="always")
def _angle_bin(q, n):
    # mirrors: task.angle_bin
    two_pi = 2.0 * math.pi
    w = (q + math.pi) - two_pi * math.floor((q + math.pi) / two_pi)
    b = int(w / (two_pi / n))
    return n - 1 if b > n - 1 else b


@njit(cache=True, inline="always")
def _velocity_bin(dq, n, limit):
    # mirrors: task.velocity_bin
    b = int(math.floor((dq + limit) / (2.0 * limit / n)))
    if b < 0:
        return 0
    return n - 1 if b > n - 1 else b


@njit(cache=True, inline="always")
def _grid_bin(v, origin, width, n):
    # mirrors: task.grid_bin
    b = int(math.floor((v - origin) / width))
    if b < 0:
        return 0
    return n - 1 if b > n - 1 else b


@njit(cache=True)
def state_index(p, st):
    """mirrors: task.state_index."""
    n = int(p[P_NBINS])
    if p[P_TOOL_STATE] != 0.0:
        x, y, _, _, _, _, _, _, _, _ = _kin(p, st[S_Q1], st[S_Q2])
        s = _grid_bin(x, p[P_TOOL_X0], p[P_TOOL_W], n) * n + _grid_bin(y, p[P_TOOL_Y0],
                                                                          p[P_TOOL_W], n)
    else:
        s = _angle_bin(st[S_Q1], n) * n + _angle_bin(st[S_Q2], n)
    nv = int(p[P_NV])
    if nv > 0:
        s = (s * nv + _velocity_bin(st[S_DQ1], nv, p[P_VLIM])) * nv
        s += _velocity_bin(st[S_DQ2], nv, p[P_VLIM])
    return s


@njit(cache=True, inline="always")
def _measure(v, std, quantum, rng):
    # mirrors: perturbation.measure
    if std > 0.0:
        v = v + std * rng.standard_normal()
    if quantum > 0.0:
        v = quantum * math.floor(v / quantum + 0.5)
    return v


@njit(cache=True)
def measured_state_index(p, st, rng, tmp):
    """The state the bins see under sensor noise and quantisation (``tmp``: scratch, len 4).

    mirrors: perturbation.measured_joints + task.state_index.  Draws q1, q2, dq1, dq2 noise in
    that order, each only when its std is > 0; never touches ``st``.
    """
    if p[P_SENSE] == 0.0:
        return state_index(p, st)
    tmp[S_Q1] = _measure(st[S_Q1], p[P_QN], p[P_QQ], rng)
    tmp[S_Q2] = _measure(st[S_Q2], p[P_QN], p[P_QQ], rng)
    tmp[S_DQ1] = _measure(st[S_DQ1], p[P_DQN], p[P_DQQ], rng)
    tmp[S_DQ2] = _measure(st[S_DQ2], p[P_DQN], p[P_DQQ], rng)
    return state_index(p, tmp)


NO_START = ("no random start found in 1,000,000 draws: the start region "
            "[episodes.start_x_min, wall.x1) is empty or too small to sample, or the "
            "parameters are not finite")
"""the error of a random start not found in ``MAX_START_TRIES`` draws"""


@njit(cache=True, inline="always")
def _start_accepted(p, q1, q2):
    # whether the drawn pose (q1, q2) is a start: in [start_x_min, wall.x1)
    x, y, _, _, _, _, _, _, _, _ = _kin(p, q1, q2)
    u, _ = _to_wall(p, x, y)
    return p[P_START_XMIN] <= x and u < p[P_X1]


@njit(cache=True, inline="always")
def _start_at_rest(st, q1, q2):
    st[S_Q1], st[S_Q2], st[S_DQ1], st[S_DQ2] = q1, q2, 0.0, 0.0
    st[S_IN_RECESS], st[S_HOLD] = 0.0, 0.0
    if st.shape[0] >= N_STATE:
        st[S_CMD_X], st[S_CMD_Y] = 0.0, 0.0  # nothing commanded yet


@njit(cache=True)
def sample_start(p, rng, st):
    """mirrors: task.sample_start.  Resets ``st`` to a random start at rest.

    At most ``MAX_START_TRIES`` draws, then a ``SimulationError``: a start region too small
    to hit (validation refuses those) or parameters that are not finite (NaN written into
    an env's ``params``) end in one error, not in a loop no signal interrupts.
    """
    for _ in range(MAX_START_TRIES):
        q1 = math.pi - 2.0 * math.pi * rng.random()
        q2 = math.pi - 2.0 * math.pi * rng.random()
        if _start_accepted(p, q1, q2):
            _start_at_rest(st, q1, q2)
            return
    raise SimulationError(NO_START)


# -- learning --------------------------------------------------------------------------------
@njit(cache=True, inline="always")
def _argmax(row):
    best, arg = row[0], 0
    for i in range(1, row.shape[0]):
        if row[i] > best:
            best, arg = row[i], i
    return arg


@njit(cache=True, inline="always")
def _greedy(p, Q, visits, s):
    """The guide action of state ``s``: the first argmax of Q(s, a) - c / sqrt(max(1, n(s,
    a))) (c = ``learning.greedy_confidence``) over the actions with at least
    ``learning.greedy_min_visits`` updates, over all when none has.  mirrors:
    learning.greedy_action."""
    return _best(p, Q, visits, s, p[P_GREEDY_LCB])


@njit(cache=True, inline="always")
def _exploit(p, Q, visits, guide, s):
    """Training's greedy action in state ``s``: the guide's, or with
    ``learning.greedy_confidence`` c > 0 the rule of the guide with c = 0 (a state never
    updated: its guide action).  mirrors: learning.exploit_action."""
    if p[P_GREEDY_LCB] == 0.0:
        return guide[s]
    for i in range(Q.shape[1]):
        if visits[s, i] > 0:
            return _best(p, Q, visits, s, 0.0)
    return guide[s]


@njit(cache=True, inline="always")
def _best(p, Q, visits, s, c):
    # the rule of _greedy with the confidence term c
    m = p[P_GREEDY_MIN]
    if m <= 0.0 and c == 0.0:
        return _argmax(Q[s])
    best, arg = 0.0, -1
    for i in range(Q.shape[1]):
        if visits[s, i] >= m:
            v = Q[s, i] - c / math.sqrt(max(1.0, visits[s, i]))
            if arg < 0 or v > best:
                best, arg = v, i
    if arg < 0:
        return _argmax(Q[s])
    return arg


@njit(cache=True)
def q_update(p, Q, visits, guide, s, a, r, s_next, success):
    """Eq. 4.3 with the terminal rule and learning-rate schedule of the config.

    mirrors: learning.q_update.  Returns (updated, done).
    """
    mode = int(p[P_TERMINAL])
    gamma = p[P_GAMMA]
    done = success and mode != TERMINAL_CONTINUE
    if done and mode == TERMINAL_SKIP:  # the success transition is never updated
        return False, True
    if done and mode == TERMINAL_TERMINAL:
        target = r
    elif done and mode == TERMINAL_ABSORB:
        target = r / (1.0 - gamma)
    else:
        target = r + gamma * Q[s_next, _argmax(Q[s_next])]
    visits[s, a] += 1
    alpha = _alpha(p, visits[s, a])
    Q[s, a] = (1.0 - alpha) * Q[s, a] + alpha * target
    guide[s] = _greedy(p, Q, visits, s)
    return True, done


@njit(cache=True, inline="always")
def _alpha(p, n):
    """The learning rate of an update that is the ``n``-th of its (s, a)."""
    alpha = p[P_ALPHA]
    if p[P_LR_MODE] == LR_MEAN or (p[P_LR_MODE] == LR_COUNT and 1.0 / n > alpha):
        alpha = 1.0 / n
    return alpha


@njit(cache=True)
def credit_previous(p, Q, visits, guide, prev, trans, n_trans, stored):
    """``learning.success_credit: hold_start``: redo the last update of the episode,
    ``prev`` = (s, a, r, Q(s, a) before it), as the success transition (target
    ``_terminal_target`` of r + success_bonus); ``stored``: it is the last of the ``n_trans``
    stored transitions, which becomes that success too.  mirrors: learning.credit_previous.
    """
    s, a = int(prev[0]), int(prev[1])
    r = prev[2] + p[P_BONUS]
    alpha = _alpha(p, visits[s, a])
    Q[s, a] = (1.0 - alpha) * prev[3] + alpha * _terminal_target(p, r)
    guide[s] = _greedy(p, Q, visits, s)
    if stored:
        trans[n_trans - 1, T_R] = r
        trans[n_trans - 1, T_DONE] = 1.0


@njit(cache=True)
def _terminal_target(p, r):
    if p[P_TERMINAL] == TERMINAL_ABSORB:
        return r / (1.0 - p[P_GAMMA])
    return r


@njit(cache=True)
def replay_sweeps(p, Q, visits, guide, trans, n_trans, V, acc, cnt):
    """Replay sweeps over the stored transitions.  mirrors: learning.replay_sweeps.

    Each sweep sets V(x) = max_a Q(x, a) for every state, then every visited Q(s, a) to the
    mean over its stored transitions of r + gamma V(s') (the terminal target when done).
    The guide table of every visited state is refreshed afterwards.
    """
    gamma = p[P_GAMMA]
    n_states, n_act = Q.shape
    for _ in range(int(p[P_REPLAY])):
        for x in range(n_states):
            V[x] = Q[x, _argmax(Q[x])]
        for i in range(n_trans):
            acc[int(trans[i, T_S]), int(trans[i, T_A])] = 0.0
            cnt[int(trans[i, T_S]), int(trans[i, T_A])] = 0.0
        for i in range(n_trans):
            s, a = int(trans[i, T_S]), int(trans[i, T_A])
            if trans[i, T_DONE] != 0.0:
                acc[s, a] += _terminal_target(p, trans[i, T_R])
            else:
                acc[s, a] += trans[i, T_R] + gamma * V[int(trans[i, T_S2])]
            cnt[s, a] += 1.0
        for i in range(n_trans):
            s, a = int(trans[i, T_S]), int(trans[i, T_A])
            if cnt[s, a] > 0.0:
                Q[s, a] = acc[s, a] / cnt[s, a]
                cnt[s, a] = -1.0  # written: later duplicates of (s, a) skip
    for i in range(n_trans):
        s = int(trans[i, T_S])
        guide[s] = _greedy(p, Q, visits, s)


@njit(cache=True, inline="always")
def _episode_epsilon(p, ep):
    eps = p[P_EPS0]
    if p[P_EPS_DECAY] > 0.0:
        eps = max(p[P_EPS_MIN], p[P_EPS0] - p[P_EPS_DECAY] * ep)
    return eps


@njit(cache=True, inline="always")
def _episode_steps(p, Q, visits, guide, rng, st, tmp, s, eps, ep, t0, t1, total, log, trans,
                   n_trans, prev, rk4):
    """Steps ``t0 .. t1 - 1`` of training episode ``ep`` from state index ``s`` (``log[t -
    t0]`` gets step t), ``total`` the reward sum so far: the steps of ``train_episodes``,
    shared with ``train_steps``.  ``prev``: (s, a, r, Q(s, a) before) of the episode's
    last updated step, s = -1 before the first (``credit_previous``).  Returns (status, s,
    reward sum, steps executed, a step succeeded, the episode is done, substeps simulated,
    transitions stored)."""
    replay = p[P_REPLAY] > 0.0
    n_act = int(p[P_NACT])
    nsub = int(p[P_NSUB])
    substeps = 0
    done_steps = 0
    succeeded = False
    done = False
    for t in range(t0, t1):
        row = log[t - t0]
        row[L_Q1], row[L_Q2], row[L_DQ1], row[L_DQ2] = st[S_Q1], st[S_Q2], st[S_DQ1], st[S_DQ2]
        carried = p[P_CREDIT_HOLD] != 0.0 and st[S_HOLD] > 0.0 and prev[0] >= 0.0
        if rng.random() > eps:
            a = _exploit(p, Q, visits, guide, s)
        else:
            a = int(rng.random() * n_act)
            if a > n_act - 1:
                a = n_act - 1
        r, success, status = learning_step(p, st, a, rk4)
        substeps += nsub
        if status != OK:
            return status, s, total, done_steps, succeeded, done, substeps, n_trans
        s_next = measured_state_index(p, st, rng, tmp)
        r_learn = r + p[P_BONUS] if success else r
        if success and carried:  # the hold began in the step before: that one succeeded
            credit_previous(p, Q, visits, guide, prev, trans, n_trans, replay)
            updated, done = False, True
        else:
            q_before = Q[s, a]
            updated, done = q_update(p, Q, visits, guide, s, a, r_learn, s_next, success)
            if updated:
                prev[0], prev[1], prev[2], prev[3] = s, a, r, q_before
        if replay and updated:
            _store_transition(trans[n_trans], s, a, r_learn, s_next, done)
            n_trans += 1
        _log_step(p, row, st, ep, t, s, a, r, Q[s, a], success)
        total += r
        done_steps += 1
        s = s_next
        if success:
            succeeded = True
        if done:
            break
    return OK, s, total, done_steps, succeeded, done, substeps, n_trans


@njit(cache=True, inline="always")
def _store_transition(tr, s, a, r_learn, s_next, done):
    """One replay-store row (``layouts.TRANSITIONS``)."""
    tr[T_S], tr[T_A], tr[T_R], tr[T_S2] = s, a, r_learn, s_next
    tr[T_DONE] = 1.0 if done else 0.0


@njit(cache=True, inline="always")
def _log_step(p, row, st, ep, t, s, a, r, q, success):
    """One step-log row (``layouts.STEP_LOG``): the step, its reward, Q and the tool's place."""
    row[L_EPISODE], row[L_STEP], row[L_STATE], row[L_ACTION] = ep, t, s, a
    row[L_REWARD], row[L_QVALUE] = r, q
    row[L_SUCCESS] = 1.0 if success else 0.0
    x, y, _, _, _, _, _, _, _, _ = _kin(p, st[S_Q1], st[S_Q2])
    row[L_X], row[L_Y] = x, y


@njit(cache=True, inline="always")
def _episode_row(row, total, done_steps, succeeded, eps):
    row[EO_MEAN_REWARD] = total / done_steps
    row[EO_STEPS] = done_steps
    row[EO_SUCCESS] = 1.0 if succeeded else 0.0
    row[EO_EPSILON] = eps


@njit(cache=True)
def train_episodes(p, Q, visits, guide, rng, first_episode, n_episodes, ep_out, log, trans,
                   n_trans, rk4):
    """Run ``n_episodes`` training episodes in place on Q, visits, guide and rng.

    mirrors: learning.reference_train.  ``ep_out[i]`` = one row of the episode output
    (``EO_*`` columns); ``log[i * steps + t]`` = one row of the step log (``L_*`` columns).
    With replay sweeps, every updated transition is appended to ``trans`` (from row
    ``n_trans``; the caller sizes it); the caller runs ``replay_sweeps`` after every episode
    (so a run without them never compiles that kernel).  ``rk4``: ``integrator_arg(p)``.
    Returns (status, episodes completed, substeps simulated, transitions stored).
    """
    _check_integrator(p, rk4)
    steps = int(p[P_STEPS])
    st = np.zeros(N_STATE)
    tmp = np.zeros(4)
    prev = np.zeros(4)
    substeps = 0
    for i in range(n_episodes):
        prev[0] = -1.0
        ep = first_episode + i
        eps = _episode_epsilon(p, ep)
        sample_start(p, rng, st)
        s = measured_state_index(p, st, rng, tmp)
        status, s, total, done_steps, succeeded, _, sub, n_trans = _episode_steps(
            p, Q, visits, guide, rng, st, tmp, s, eps, ep, 0, steps, 0.0,
            log[i * steps:(i + 1) * steps], trans, n_trans, prev, rk4)
        substeps += sub
        if status != OK:
            return status, i, substeps, n_trans
        _episode_row(ep_out[i], total, done_steps, succeeded, eps)
    return OK, n_episodes, substeps, n_trans


@njit(cache=True)
def train_steps(p, Q, visits, guide, rng, ep, t0, n_steps, st, carry, ep_row, log, trans,
                n_trans, rk4):
    """Steps ``t0 .. t0 + n_steps - 1`` of training episode ``ep``: one episode of
    ``train_episodes`` split into calls of bounded work, with the same draws in the same
    order, so that the loop calling it sees a signal between two calls of a long episode.

    ``t0 == 0`` begins the episode (its start is sampled); between calls ``st`` (the arm)
    and ``carry`` (``layouts.EPISODE_CARRY``) hold it.  ``log[j]`` gets step ``t0 + j``.
    When the episode ends, ``ep_row`` gets its ``EO_*`` row.  ``rk4``:
    ``integrator_arg(p)``.  Returns (status, steps executed, substeps simulated, transitions
    stored, the episode ended).
    """
    _check_integrator(p, rk4)
    steps = int(p[P_STEPS])
    tmp = np.zeros(4)
    if t0 == 0:
        carry[C_EPSILON] = _episode_epsilon(p, ep)
        sample_start(p, rng, st)
        carry[C_STATE] = measured_state_index(p, st, rng, tmp)
        carry[C_REWARD_SUM], carry[C_STEPS], carry[C_SUCCEEDED] = 0.0, 0.0, 0.0
        carry[C_PREV_STATE] = -1.0
    t1 = min(t0 + n_steps, steps)
    eps = carry[C_EPSILON]
    status, s, total, n, succeeded, done, sub, n_trans = _episode_steps(
        p, Q, visits, guide, rng, st, tmp, int(carry[C_STATE]), eps, ep, t0, t1,
        carry[C_REWARD_SUM], log, trans, n_trans, carry[C_PREV_STATE:C_PREV_STATE + 4], rk4)
    carry[C_STATE], carry[C_REWARD_SUM] = s, total
    carry[C_STEPS] += n
    if succeeded:
        carry[C_SUCCEEDED] = 1.0
    ended = done or t0 + n == steps
    if status == OK and ended:
        _episode_row(ep_row, total, int(carry[C_STEPS]), carry[C_SUCCEEDED] != 0.0, eps)
    return status, n, sub, n_trans, ended


# -- evaluation ------------------------------------------------------------------------------
@njit(cache=True)
def rollout(p, st, n_substeps, policy, guide, const_action, actions, lookup_every_substep,
            rng, rec, record, stop_at_success=False):
    """Simulate ``n_substeps`` from ``st`` under a policy; ``rec`` gets one row per substep.

    policy: POLICY_GUIDE (guide table of the current state), POLICY_RANDOM (uniform),
    POLICY_CONSTANT (``const_action``) or POLICY_SEQUENCE (``actions[step]``).  The action
    is chosen once per step duration, or every substep with ``lookup_every_substep``.
    With ``stop_at_success`` it returns after the substep of success, ``st`` holding the
    state the force hand-over starts from (pass it always: an omitted argument is another
    signature and compiles the kernel once more).
    Returns the summary tuple of ``layouts.ROLLOUT`` (``layouts.RolloutSummary`` by name).
    The loop is written out whole: split into inlined helpers (the policy's action, the
    contact events) it ran 3-6 % slower.
    """
    nsub = int(p[P_NSUB])
    n_act = int(p[P_NACT])
    m = (p[P_NACT] - 1.0) / 2.0
    hold = p[P_HOLD]
    dt = p[P_DT]
    first_contact, recess, success_at = -1, -1, -1
    peak, last, stage1 = 0.0, 0.0, 0
    a = 0
    fcx, fcy = 0.0, 0.0
    tmp = np.zeros(4)
    # command delay line: the command (Fx, Fy) of substep k is applied at substep k + n_delay
    n_delay = int(p[P_DELAY])
    line = np.zeros((max(n_delay, 1), 2))
    if n_delay > 0 and st.shape[0] >= N_STATE:
        line[:, 0], line[:, 1] = st[S_CMD_X], st[S_CMD_Y]
    for k in range(n_substeps):
        if k % nsub == 0 or lookup_every_substep:
            if policy == POLICY_GUIDE:
                a = guide[measured_state_index(p, st, rng, tmp)]
            elif policy == POLICY_RANDOM:
                if k % nsub == 0:
                    a = int(rng.random() * n_act)
                    if a > n_act - 1:
                        a = n_act - 1
            elif policy == POLICY_CONSTANT:
                a = const_action
            else:  # POLICY_SEQUENCE
                a = actions[min(k // nsub, actions.shape[0] - 1)]
            theta = (a - m) * math.pi / m + p[P_FDIR]
            fcx, fcy = p[P_FORCE] * math.cos(theta), p[P_FORCE] * math.sin(theta)
        ux, uy = fcx, fcy
        if n_delay > 0:
            j = k % n_delay
            ux, uy = line[j, 0], line[j, 1]
            line[j, 0], line[j, 1] = fcx, fcy
        if st.shape[0] >= N_STATE:
            st[S_CMD_X], st[S_CMD_Y] = fcx, fcy
        q1, q2, dq1, dq2 = st[S_Q1], st[S_Q2], st[S_DQ1], st[S_DQ2]
        x, y, vx, vy, fx, fy = substep(p, st, ux, uy, p[P_RK4] != 0.0)
        f = math.sqrt(fx * fx + fy * fy)
        if f > 0.0:
            if first_contact < 0:
                first_contact = k
            if st[S_IN_RECESS] == 0.0:
                stage1 = 1
        if f > peak:
            peak = f
        last = f
        if st[S_IN_RECESS] != 0.0 and recess < 0:
            recess = k
        if st[S_HOLD] > hold and success_at < 0:
            success_at = k
        if record:
            _record_row(rec[k], k * dt, q1, q2, dq1, dq2, x, y, vx, vy, fx, fy, ux, uy, a, st)
        if _blown_up(p, st):
            return (BLOWN_UP, first_contact, recess, success_at, peak, last, stage1, k + 1)
        if stop_at_success and success_at == k:
            return (OK, first_contact, recess, success_at, peak, last, stage1, k + 1)
    return (OK, first_contact, recess, success_at, peak, last, stage1, n_substeps)


@njit(cache=True)
def greedy_success(p, st, guide, n_substeps, rng, rk4):
    """The greedy policy of ``guide`` from ``st`` until success, for at most ``n_substeps``.

    The outcome of ``rollout(POLICY_GUIDE, lookup per step, stop_at_success=True)`` in its
    (status, success) part, stepped by ``learning_step``: the end-of-training probe then
    reuses the training kernel's compiled step, and a command that trains never compiles
    ``rollout``.  A horizon that is not a whole number of steps ends with a shorter step.
    A start that succeeds and blows up within one step counts as blown up.
    ``rk4``: ``integrator_arg(p)``.  Returns (status, success).
    """
    _check_integrator(p, rk4)
    nsub = int(p[P_NSUB])
    tmp = np.zeros(4)
    k = 0
    while k < n_substeps:
        a = guide[measured_state_index(p, st, rng, tmp)]
        if n_substeps - k >= nsub:
            _, success, status = learning_step(p, st, a, rk4)
        else:  # the last, partial step
            short = p.copy()
            short[P_NSUB] = n_substeps - k
            _, success, status = learning_step(short, st, a, rk4)
        if status != OK:
            return status, False
        if success:
            return OK, True
        k += nsub
    return OK, False



@njit(cache=True, inline="always")
def _regulator_command(p, st, f_ref, gains, f_meas, integral):
    # the PI law of ``regulate`` at state ``st``: (u_x, u_y, the integral after it)
    dt = p[P_DT]
    _, _, J11, J12, J21, J22, _, _, _, _ = _kin(p, st[S_Q1], st[S_Q2])
    vx = J11 * st[S_DQ1] + J12 * st[S_DQ2]
    vy = J21 * st[S_DQ1] + J22 * st[S_DQ2]
    e = f_ref - f_meas
    ux = f_ref + gains[G_KP] * e + gains[G_KI] * (integral + e * dt) - gains[G_DAMPING] * vx
    if ux > gains[G_FORCE_LIMIT]:
        ux = gains[G_FORCE_LIMIT]
    elif ux < 0.0:
        ux = 0.0
    else:
        integral += e * dt
    return ux, -gains[G_TANGENTIAL_DAMPING] * vy, integral


@njit(cache=True)
def regulate(p, st, n_substeps, k0, f_ref, gains, f_meas, rec, record, rng=None):
    """Force hand-over: PI on the measured normal contact force, damped tangentially.

    mirrors: evaluation.reference_regulate.  The wall normal is +x.  Each substep uses the
    contact force measured by the previous substep (``f_meas`` for the first one):
    e = f_ref - f_meas,  u_x = f_ref + Kp e + Ki int(e) - Dn v_x (clamped to [0, umax],
    the integral frozen while saturated),  u_y = -Dt v_y.  ``rec`` rows continue at
    substep ``k0``; their R_ACTION is -1.  With ``rng``, the measured force carries the
    sensor noise and quantisation of ``perturbation.force_*`` (``_measure``); the
    recorded force stays the true one.  Returns (status, substeps simulated).
    """
    dt = p[P_DT]
    integral = 0.0
    for k in range(n_substeps):
        q1, q2, dq1, dq2 = st[S_Q1], st[S_Q2], st[S_DQ1], st[S_DQ2]
        ux, uy, integral = _regulator_command(p, st, f_ref, gains, f_meas, integral)
        x, y, vx, vy, fx, fy = substep(p, st, ux, uy, p[P_RK4] != 0.0)
        f_meas = fx
        if rng is not None:
            f_meas = _measure(fx, p[P_FN], p[P_FQ], rng)
        if record:
            _record_row(rec[k], (k0 + k) * dt, q1, q2, dq1, dq2, x, y, vx, vy, fx, fy, ux, uy,
                        -1.0, st)
        if _blown_up(p, st):
            return BLOWN_UP, k + 1
    return OK, n_substeps


# -- environment -----------------------------------------------------------------------------
# Layouts of the event buffer ``ev`` (EV_*) and the observation ``obs`` (O_*): layouts.py.


@njit(cache=True)
def env_observe(p, st, ev, obs):
    """The state ``st`` as the env shows it: ``ev[EV_X:]`` and the continuous ``obs``.

    Tool position and velocity, the in-recess latch as the next substep will see it (the
    latch rule of ``substep``) and the contact force that substep would start with, plus the
    learner's state index.  ``st`` is not changed.
    """
    q1, q2, dq1, dq2 = st[S_Q1], st[S_Q2], st[S_DQ1], st[S_DQ2]
    finite = (math.isfinite(q1) and math.isfinite(q2) and math.isfinite(dq1)
              and math.isfinite(dq2))
    if not finite:
        q1, q2, dq1, dq2 = 0.0, 0.0, 0.0, 0.0  # a blown-up state: show a harmless one
    x, y, J11, J12, J21, J22, _, _, _, _ = _kin(p, q1, q2)
    in_recess = st[S_IN_RECESS] != 0.0
    u, w = _to_wall(p, x, y)  # the latch lives in the (tilted) wall's frame
    if u <= p[P_X1]:
        in_recess = False
    elif abs(w) < p[P_GAP]:
        in_recess = True
    vx = J11 * dq1 + J12 * dq2
    vy = J21 * dq1 + J22 * dq2
    fx, fy = _wall_force(p, x, y, vx, vy, in_recess)
    ev[EV_X], ev[EV_Y], ev[EV_VX], ev[EV_VY], ev[EV_FX], ev[EV_FY] = x, y, vx, vy, fx, fy
    ev[EV_LATCH] = 1.0 if in_recess else 0.0
    ev[EV_STATE] = state_index(p, st) if finite else 0.0
    obs[O_COS1], obs[O_SIN1] = math.cos(q1), math.sin(q1)
    obs[O_COS2], obs[O_SIN2] = math.cos(q2), math.sin(q2)
    obs[O_DQ1], obs[O_DQ2], obs[O_X], obs[O_Y], obs[O_VX], obs[O_VY] = dq1, dq2, x, y, vx, vy
    obs[O_FX], obs[O_FY], obs[O_LATCH] = fx, fy, ev[EV_LATCH]


@njit(cache=True, inline="always")
def _env_step(p, st, action, n_substeps, stop_at_success, ev, obs):
    # mirrors: learning_step (the same reward, success and blow-up rule, bit for bit), with
    # the events of rollout (first contact, recess, success substep, peak and last |F_ext|)
    fcx, fcy = _command(p, action)
    hold = p[P_HOLD]
    reward = -np.inf
    success = False
    status = OK
    contact_k, recess_k, success_k = -1, -1, -1
    f_success, peak, last, stage1 = 0.0, 0.0, 0.0, 0
    n = 0
    ux, uy, n_delay = _start_command(p, st, fcx, fcy)
    for k in range(n_substeps):
        if k == n_delay:
            ux, uy = fcx, fcy
        x, _, _, _, fx, fy = substep(p, st, ux, uy, p[P_RK4] != 0.0)
        n = k + 1
        if k > 0 and x > reward:
            reward = x
        last = math.sqrt(fx * fx + fy * fy)
        contact_k, stage1, peak, recess_k = _contact_events(st, k, last, contact_k, stage1,
                                                            peak, recess_k)
        if st[S_HOLD] > hold:
            success = True
            if success_k < 0:
                success_k = k
                f_success = fx
        if _blown_up(p, st):
            status = BLOWN_UP
            break
        if stop_at_success and success:
            break
    if status == OK:
        x, _, _, _, _, _, _, _, _, _ = _kin(p, st[S_Q1], st[S_Q2])
        if x > reward:
            reward = x
    ev[EV_REWARD], ev[EV_STATUS], ev[EV_NSIM] = reward, status, n
    ev[EV_SUCCESS] = 1.0 if success else 0.0
    ev[EV_CONTACT_K], ev[EV_RECESS_K], ev[EV_SUCCESS_K] = contact_k, recess_k, success_k
    ev[EV_F_SUCCESS], ev[EV_PEAK], ev[EV_LAST], ev[EV_STAGE1] = f_success, peak, last, stage1
    env_observe(p, st, ev, obs)


@njit(cache=True)
def env_step(p, st, action, n_substeps, stop_at_success, ev, obs):
    """One env step in place on ``st``: hold ``action`` for ``n_substeps`` substeps.

    mirrors: learning_step (a full step gives its reward, success and state bit for bit;
    the reward stays -inf if the first substep blows up).  ``ev`` gets the
    ``layouts.ENV_EVENTS`` slots, ``obs`` the ``layouts.OBSERVATION`` of the state after it.
    With
    ``stop_at_success`` the step ends after the substep that reaches success.
    """
    _env_step(p, st, action, n_substeps, stop_at_success, ev, obs)


@njit(cache=True)
def env_step_many(P, st, actions, step_mask, n_substeps, ev, obs):
    """``env_step`` for every row i of ``st`` with ``step_mask[i]``; the others are observed.

    The vector env: row i of ``P`` holds copy i's packed parameters (so copies may differ),
    and rows without the mask were just reset and only get ``env_observe``.
    """
    for i in range(st.shape[0]):
        if step_mask[i]:
            _env_step(P[i], st[i], actions[i], n_substeps, False, ev[i], obs[i])
        else:
            env_observe(P[i], st[i], ev[i], obs[i])


@njit(cache=True, inline="always")
def _potential(p, x, y):
    # mirrors: task.potential (0 unless learning.reward is progress)
    if p[P_REWARD] != PROGRESS:
        return 0.0
    u, w = _to_wall(p, x, y)
    return -math.sqrt((u - p[P_X2]) ** 2 + w * w)


@njit(cache=True, inline="always")
def _step_reward(p, x0, y0, e, bonus, end_on_success):
    # mirrors: task.step_reward; (x0, y0) is the tool before the step, ``e`` its events
    success = e[EV_SUCCESS] != 0.0
    blown_up = e[EV_STATUS] != OK
    if p[P_REWARD] == FURTHEST_X:
        if blown_up:
            return 0.0
        return e[EV_REWARD] + bonus if success else e[EV_REWARD]
    phi0 = _potential(p, x0, y0)
    if blown_up:  # as bad as never succeeding, from here on
        return -p[P_STEP_COST] / (1.0 - p[P_GAMMA]) - phi0
    r = -p[P_STEP_COST] + bonus if success else -p[P_STEP_COST]
    if success and end_on_success:  # Phi of a terminal state is 0
        return r - phi0
    return r + p[P_GAMMA] * _potential(p, e[EV_X], e[EV_Y]) - phi0


@njit(cache=True)
def env_reward(p, x0, y0, e, bonus, end_on_success):
    """The env's reward of the step whose events ``env_step`` wrote into ``e``, the tool at
    (``x0``, ``y0``) [m] before it (``learning.reward``, code ``p[P_REWARD]``).

    mirrors: task.step_reward.  furthest_x: ``e[EV_REWARD]`` plus ``bonus`` at success, 0 on
    a blow-up; sparse and progress: ``-p[P_STEP_COST]`` plus ``bonus`` at success, plus
    (progress) gamma Phi(s') - Phi(s) with Phi(s') = 0 after a terminal step, and
    ``-p[P_STEP_COST] / (1 - gamma) - Phi(s)`` on a blow-up.
    """
    return _step_reward(p, x0, y0, e, bonus, end_on_success)


@njit(cache=True, inline="always")
def _vector_copy(p, st, action, resetting, n_substeps, t, i, horizon, bonus, end_on_success,
                 e, obs, reward, terminated, truncated):
    # copy i of ``env_vector_step`` (row i of t, reward, terminated and truncated)
    if resetting:
        env_observe(p, st, e, obs)
        e[EV_SUCCESS], e[EV_STATUS] = 0.0, OK
        t[i] = 0
        reward[i], terminated[i], truncated[i] = 0.0, False, False
        return
    x0, y0 = e[EV_X], e[EV_Y]  # the tool before the step (its last observation)
    _env_step(p, st, action, n_substeps, False, e, obs)
    t[i] += 1
    success = e[EV_SUCCESS] != 0.0
    blown_up = e[EV_STATUS] != OK
    reward[i] = _step_reward(p, x0, y0, e, bonus, end_on_success)
    terminated[i] = blown_up or (success and end_on_success)
    truncated[i] = t[i] >= horizon


@njit(cache=True, inline="always")
def _first_bad_action(P, actions, resetting):
    # the first copy stepping with an action outside [0, n_actions), or -1
    n_act = P[0, P_NACT]
    for i in range(actions.shape[0]):
        if not resetting[i] and not 0 <= actions[i] < n_act:
            return i
    return -1


@njit(cache=True)
def env_vector_step(P, st, actions, resetting, n_substeps, t, horizon, bonus, end_on_success,
                    ev, obs, reward, terminated, truncated):
    """One step of the vector env with Gymnasium's next-step autoreset, in one call.

    Copies with ``resetting[i]`` were just reset (their start drawn by the caller): they are
    only observed, with reward 0 and both flags False.  The others take ``env_step`` with
    ``actions[i]`` and get the single env's reward (plus ``bonus`` on success), flags
    (terminated on blow-up, and on success if ``end_on_success``; truncated once ``t[i]``
    reaches ``horizon``) and step count ``t``.  Returns -1, or the index of the first action
    outside [0, n_actions) (then nothing is stepped).
    """
    bad = _first_bad_action(P, actions, resetting)
    if bad >= 0:
        return bad
    for i in range(st.shape[0]):
        _vector_copy(P[i], st[i], actions[i], resetting[i], n_substeps, t, i, horizon, bonus,
                     end_on_success, ev[i], obs[i], reward, terminated, truncated)
    return -1


# The vector env shares its steps among threads from this many copies on (and only with more
# than one thread): below it, waking the threads costs more than it saves.
PARALLEL_MIN_COPIES = 8


SHARED_CHUNK = 4
"""copies a thread claims at a time when threads share a vector step (about 40 us of
stepping; ``sim.sharing``)"""


@njit(cache=True, inline="always")
def _vector_claims(P, st, actions, resetting, n_substeps, t, horizon, bonus, end_on_success,
                   ev, obs, reward, terminated, truncated, ctl, tag):
    # the chunks of the step tagged ``tag`` this thread claims, stepped as ``env_vector_step``
    n = st.shape[0]
    while True:
        k = claim(ctl, tag, n, SHARED_CHUNK)
        if k < 0:
            return
        end = min(k + SHARED_CHUNK, n)
        for i in range(k, end):
            _vector_copy(P[i], st[i], actions[i], resetting[i], n_substeps, t, i, horizon,
                         bonus, end_on_success, ev[i], obs[i], reward, terminated, truncated)
        finished(ctl, end - k)


@njit(cache=True, nogil=True)
def env_vector_step_shared(P, st, actions, resetting, n_substeps, t, horizon, bonus,
                           end_on_success, ev, obs, reward, terminated, truncated, ctl, tag):
    """``env_vector_step`` shared with the workers of ``ctl`` (``sim.sharing.Workers``
    serving ``env_vector_serve`` on the same arrays): opens the step tagged ``tag``, steps
    chunks of ``SHARED_CHUNK`` copies until none is left, and returns (-1, or the first bad
    action's copy, as ``env_vector_step``; then nothing is stepped) once every copy is done.
    Each copy is stepped by one thread, so the result is the serial kernel's bit for bit
    (tests/test_kernels.py)."""
    bad = _first_bad_action(P, actions, resetting)
    if bad >= 0:
        return bad
    open_step(ctl, tag)
    _vector_claims(P, st, actions, resetting, n_substeps, t, horizon, bonus, end_on_success,
                   ev, obs, reward, terminated, truncated, ctl, tag)
    wait_all(ctl, st.shape[0])
    return -1


@njit(cache=True, nogil=True)
def env_vector_serve(P, st, actions, resetting, n_substeps, t, horizon, bonus,
                     end_on_success, ev, obs, reward, terminated, truncated, ctl):
    """A worker of ``env_vector_step_shared``: waits for each step it opens on ``ctl`` and
    steps chunks of it, until told to stop (``sim.sharing``)."""
    tag = 0
    while True:
        tag = await_step(ctl, tag)
        if tag < 0:
            return
        _vector_claims(P, st, actions, resetting, n_substeps, t, horizon, bonus,
                       end_on_success, ev, obs, reward, terminated, truncated, ctl, tag)


@njit(cache=True)
def sample_start_from(p, u, pos, tries, st):
    """mirrors: sample_start, with its uniform draws read in order from ``u[pos:]``:
    ``Generator.random(k)`` gives the numbers of k calls of ``random()``, so a vector env draws
    them in bulk and passes no Generator to the kernel (unboxing one costs about 11 us a call).

    At most ``tries`` draws of a pose.  Returns the position after the last number used, with
    ``st`` the start at rest; or -1 when ``u`` runs out first (``st`` untouched: the caller
    draws more and goes on with ``tries`` less the ``(len(u) - pos) // 2`` poses tried); a
    ``SimulationError`` when the tries run out first.
    """
    for _ in range(tries):
        if pos + 2 > u.shape[0]:
            return -1
        q1 = math.pi - 2.0 * math.pi * u[pos]
        q2 = math.pi - 2.0 * math.pi * u[pos + 1]
        pos += 2
        if _start_accepted(p, q1, q2):
            _start_at_rest(st, q1, q2)
            return pos
    raise SimulationError(NO_START)


def integrator_arg(p: np.ndarray) -> bool | None:
    """The ``rk4`` argument of ``learning_step``, ``train_episodes`` and ``greedy_success``
    for the packed parameters ``p``: True for RK4, None for semi-implicit Euler (so that
    numba compiles no RK4 code for it; see ``substep``)."""
    return True if p[P_RK4] != 0.0 else None


def use_parallel(n_copies: int) -> bool:
    """Whether a vector env of ``n_copies`` may share its steps among threads
    (``env_vector_step_shared``: at least ``PARALLEL_MIN_COPIES`` copies and more than one
    thread); whether it does is the env's choice (its ``threads``)."""
    return n_copies >= PARALLEL_MIN_COPIES and numba.config.NUMBA_NUM_THREADS > 1


def thread_count() -> int:
    """The number of threads a vector env may share its steps among (``NUMBA_NUM_THREADS``,
    default: one per CPU)."""
    return int(numba.config.NUMBA_NUM_THREADS)


class _CompileNotice(numba.core.event.Listener):
    """``kernel_cache.announce()`` when numba starts compiling a kernel of this module (a
    kernel loaded from numba's cache compiles nothing)."""

    def on_start(self, event: numba.core.event.Event) -> None:
        dispatcher = (event.data or {}).get("dispatcher")
        if getattr(getattr(dispatcher, "py_func", None), "__module__", None) == __name__:
            from forcerl_cli.sim import kernel_cache

            kernel_cache.announce()

    def on_end(self, event: numba.core.event.Event) -> None:
        pass


numba.core.event.register("numba:compile", _CompileNotice())


def compiled_in_digest() -> str:
    """The ``COMPILED_IN`` digest of the constants as they are now (first 16 hex of SHA-256)."""
    import hashlib

    def constant(value: object) -> bool:
        if isinstance(value, dict):
            return all(constant(k) and constant(v) for k, v in value.items())
        if isinstance(value, tuple):
            return all(constant(v) for v in value)
        return isinstance(value, (bool, int, float, str))

    values = sorted((name, repr(sorted(value.items()) if isinstance(value, dict) else value))
                    for name, value in globals().items()
                    if name.isupper() and name != "COMPILED_IN" and constant(value))
    return hashlib.sha256(repr(values).encode()).hexdigest()[:16]


if compiled_in_digest() != COMPILED_IN:
    raise ImportError(f"{__file__}: a constant compiled into the kernels changed (COMPILED_IN = "
                      f"{COMPILED_IN!r}); set COMPILED_IN = {compiled_in_digest()!r} in this "
                      "file, which also makes numba discard its cached kernels")
