"""Compiled (numba) loops of the spatial arm: the controller, the substep, the learning step
of many copies in one call and the observation (``docs/spatial.md``).  Each mirrors a
function of ``sim.spatial_reference`` (named in its docstring), which
``tests/test_spatial_physics.py`` checks it against.

MuJoCo is called by name from its shared library, as ``sim.mujoco_kernels`` does
(``mujoco_kernels.load_library`` makes it visible): ``mj_step1``, ``mj_step2``,
``mj_kinematics``, ``mj_comPos``, ``mj_jacSite`` and ``mj_solveM`` take the model's and the
data's addresses.  A copy's
arrays (``qpos``, ``qvel``, ``qfrc_applied``, ``site_xpos``, ``sensordata``) are MuJoCo's
own memory, viewed from their addresses (``_view``: an address made a pointer by a small
numba intrinsic, then ``numba.carray``), one row of the address table ``A`` per copy
(``ADDRESSES``), so the copies need no Python between them.

A substep (``substep``): ``mj_step1`` (kinematics and velocities at the current state); the
tool site's Jacobian J (3 x n, the arm's columns) and the tool's velocity J dq; the latch;
the controller tau = J^T F + N^T tau_posture written into ``qfrc_applied``; ``mj_step2``
(constraint forces, the acceleration-stage sensors, the integration); then the
floor's normal force (the ``touch`` sensor) and the plate task's success counter; the surface
task's distance slid is counted per learning step (``slide_after``).  A learning step
(``learning_step``) holds one force for ``simulation.step_duration`` and ends with the
kinematics of the state it ends in (``finish``): the observation's joints and tool are that
state's; its wrist force and torque, the floor's force and the contacts are those of the
step's last substep (MuJoCo's acceleration stage, 2 ms earlier), as a sensor read at the
controller's rate gives them.
"""

from __future__ import annotations

import hashlib
import math

import numpy as np
from numba import carray, njit, types
from numba.extending import intrinsic

from forcerl_cli.sim.layouts import (
    BLOWN_UP,
    OK,
    SC_APPLIED_X,
    SC_APPLIED_Y,
    SC_APPLIED_Z,
    SC_CMD_X,
    SC_CMD_Y,
    SC_CMD_Z,
    SC_FLOOR_FORCE,
    SC_HOLD,
    SC_LATCH,
    SC_SLID,
    SC_VX,
    SC_VY,
    SC_VZ,
)
from forcerl_cli.sim.sharing import SOURCE_DIGEST, await_step, claim, finished, wait_all

# -- the packed parameters of one copy (``sim.spatial.pack``) --------------------------------
(P_TASK, P_NSUB, P_DT, P_HOLD, P_FTHR, P_VMAX, P_DELAY, P_KP, P_KD, P_LAMBDA) = range(10)
P_R = 10
"""the plate's rotation, row-major (9): its columns the plate's x, y and normal, world"""
P_PX, P_PY, P_PZ = 19, 20, 21
"""the plate's top-face centre, world [m]"""
(P_U, P_V, P_HALF, P_DEPTH, P_RADIUS, P_GX, P_GY, P_GZ, P_TARGET, P_TOL, P_SLIDE, P_BONUS,
 P_GAMMA, P_REWARD, P_SITE, P_NQ, P_NV, P_NSITE, P_NSENSOR, P_FADR, P_TADR,
 P_TOUCH, P_DX) = range(22, 45)
N_P = 45

TASK_PLATE, TASK_SURFACE = 0, 1
REWARD_DEPTH, REWARD_PROGRESS = 0, 1
STEP_COST = 0.1
"""the progress reward's cost per step"""

LAMBDA = 1e-6
"""regularisation of the tool's Cartesian mass, Lambda = (J M^-1 J^T + LAMBDA I)^-1 [1/kg]:
it keeps the null-space projector finite at a singular pose"""

# -- the address table of a copy (``sim.spatial.SpatialArm``: one row per copy) ---------------
A_MODEL, A_DATA, A_QPOS, A_QVEL, A_QFRC, A_SITE_XPOS, A_SENSOR = range(7)
N_A = 7
ADDRESSES = ("model", "data", "qpos", "qvel", "qfrc_applied", "site_xpos", "sensordata")

SHARING_SOURCE = SOURCE_DIGEST
"""``sim.sharing``'s digest: its claiming functions are compiled into ``batch_step_join``"""

COMPILED_IN = "a102762bb5e08a24"
"""Digest of the upper-case constants compiled into these kernels (this module's, those it
imports from ``layouts``): numba keys its cache on this file's bytes alone, so the module
refuses to import until this line is set to the new ``compiled_in_digest()`` after a
constant changed, and that edit is what discards the stale cache (as ``sim.kernels``)."""

_step1 = types.ExternalFunction("mj_step1", types.void(types.intp, types.intp))
_step2 = types.ExternalFunction("mj_step2", types.void(types.intp, types.intp))
_kinematics = types.ExternalFunction("mj_kinematics", types.void(types.intp, types.intp))
_com_pos = types.ExternalFunction("mj_comPos", types.void(types.intp, types.intp))
_solve_m = types.ExternalFunction(
    "mj_solveM", types.void(types.intp, types.intp, types.intp, types.intp, types.int32))
_jac_site = types.ExternalFunction(
    "mj_jacSite", types.void(types.intp, types.intp, types.intp, types.intp, types.int32))


@intrinsic
def _pointer(typingctx, address):
    """The address (an intp) as a float64 pointer."""
    sig = types.CPointer(types.float64)(types.intp)

    def codegen(context, builder, signature, args):
        return builder.inttoptr(args[0], context.get_value_type(types.CPointer(types.float64)))

    return sig, codegen


@njit(cache=True, inline="always")
def _view(address, n):
    """MuJoCo's array of ``n`` float64 at ``address``, as a numpy array (no copy)."""
    return carray(_pointer(address), (n,))


@njit(cache=True, inline="always")
def _tool_velocity(J, qvel):
    """v = J dq (J the full 3 x nv Jacobian)."""
    vx, vy, vz = 0.0, 0.0, 0.0
    for k in range(J.shape[1]):
        vx += J[0, k] * qvel[k]
        vy += J[1, k] * qvel[k]
        vz += J[2, k] * qvel[k]
    return vx, vy, vz


@njit(cache=True, inline="always")
def _solve3(A, b, x):
    """x = A^-1 b for a 3 x 3 A (Cramer's rule)."""
    c00 = A[1, 1] * A[2, 2] - A[1, 2] * A[2, 1]
    c01 = A[1, 2] * A[2, 0] - A[1, 0] * A[2, 2]
    c02 = A[1, 0] * A[2, 1] - A[1, 1] * A[2, 0]
    det = A[0, 0] * c00 + A[0, 1] * c01 + A[0, 2] * c02
    x[0] = (b[0] * c00 + b[1] * (A[0, 2] * A[2, 1] - A[0, 1] * A[2, 2])
            + b[2] * (A[0, 1] * A[1, 2] - A[0, 2] * A[1, 1])) / det
    x[1] = (b[0] * c01 + b[1] * (A[0, 0] * A[2, 2] - A[0, 2] * A[2, 0])
            + b[2] * (A[0, 2] * A[1, 0] - A[0, 0] * A[1, 2])) / det
    x[2] = (b[0] * c02 + b[1] * (A[0, 1] * A[2, 0] - A[0, 0] * A[2, 1])
            + b[2] * (A[0, 0] * A[1, 1] - A[0, 1] * A[1, 0])) / det


@njit(cache=True)
def controller(p, a, JT, qpos, qvel, dofs, qadr, home, F, v, tau, X, A):
    """The joint torques of the arm's dofs (``tau``): tau = J^T (F - D v) + N^T tau_posture,
    N^T = I - J^T Lambda J M^-1 the dynamically consistent null-space projector, Lambda =
    (J M^-1 J^T + lambda I)^-1 the tool's Cartesian mass, tau_posture = -posture_stiffness
    (q - home) - posture_damping dq.  ``JT`` (4 x nv) holds J (3 x nv, the tool site's
    Jacobian at the state of ``mj_step1``, whose factorisation of M ``mj_solveM`` uses) and
    below it tau_posture, written here; ``X`` (4 x nv) and ``A`` (3 x 5) are work arrays.
    mirrors: spatial_reference.controller."""
    n = dofs.shape[0]
    nv = JT.shape[1]
    kp, kd = p[P_KP], p[P_KD]
    for k in range(nv):
        JT[3, k] = 0.0
    for i in range(n):
        JT[3, dofs[i]] = -kp * (qpos[qadr[i]] - home[i]) - kd * qvel[dofs[i]]
    _solve_m(a[A_MODEL], a[A_DATA], X.ctypes.data, JT.ctypes.data, np.int32(4))
    for r in range(3):  # A = [J M^-1 J^T + lambda I | J M^-1 tau_posture | z]
        for c in range(4):
            s = 0.0
            for k in range(nv):
                s += JT[r, k] * X[c, k]
            A[r, c] = s + (p[P_LAMBDA] if r == c else 0.0)
    _solve3(A, A[:, 3], A[:, 4])
    g0 = F[0] - p[P_DX] * v[0] - A[0, 4]
    g1 = F[1] - p[P_DX] * v[1] - A[1, 4]
    g2 = F[2] - p[P_DX] * v[2] - A[2, 4]
    for i in range(n):
        k = dofs[i]
        tau[i] = JT[0, k] * g0 + JT[1, k] * g1 + JT[2, k] * g2 + JT[3, k]


@njit(cache=True, inline="always")
def _local(p, x, y, z):
    """The tool's centre in the plate's frame: (u, v, height above the top)."""
    dx, dy, dz = x - p[P_PX], y - p[P_PY], z - p[P_PZ]
    r = P_R
    return (p[r] * dx + p[r + 3] * dy + p[r + 6] * dz,
            p[r + 1] * dx + p[r + 4] * dy + p[r + 7] * dz,
            p[r + 2] * dx + p[r + 5] * dy + p[r + 8] * dz)


@njit(cache=True, inline="always")
def _inside(p, u, v):
    """The tool's centre is inside the opening's footprint."""
    return abs(u - p[P_U]) < p[P_HALF] and abs(v - p[P_V]) < p[P_HALF]


@njit(cache=True)
def latch_after(p, latch, u, v, h):
    """The latch at a tool centre (u, v, h) of the plate's frame: set below the top inside
    the opening's footprint, cleared above the top.  mirrors: spatial_reference.latch_after."""
    if h >= 0.0:
        return False
    if p[P_TASK] == TASK_PLATE and _inside(p, u, v):
        return True
    return latch


@njit(cache=True)
def depth_term(p, latch, u, v, h):
    """The depth reward's term of one state: the tool centre's depth below the plate's top,
    counted beyond -tool_radius (resting on the top) only while latched or inside the
    opening's footprint.  mirrors: spatial_reference.depth_term."""
    d = -h
    if p[P_TASK] == TASK_PLATE and (latch or _inside(p, u, v)):
        return d
    return min(d, -p[P_RADIUS])


@njit(cache=True)
def blown_reward(p, best, first):
    """The reward of a step that blows up: under progress, the value of never succeeding,
    -STEP_COST / (1 - gamma); under depth, the step's best depth so far (the first substep's
    when the blow-up comes at once).  mirrors: spatial_reference.blown_reward."""
    if p[P_REWARD] == REWARD_PROGRESS:
        return -STEP_COST / (1.0 - p[P_GAMMA])
    return best if best > -np.inf else first


@njit(cache=True)
def potential(p, x, y, z, h, slid):
    """Phi of the progress reward: plate, minus the distance to the floor's centre
    (``SceneInfo.goal``); surface, minus the tool's height above contact and the distance
    still to slide.  mirrors: spatial_reference.potential."""
    if p[P_TASK] == TASK_PLATE:
        dx, dy, dz = x - p[P_GX], y - p[P_GY], z - p[P_GZ]
        return -math.sqrt(dx * dx + dy * dy + dz * dz)
    return -max(h - p[P_RADIUS], 0.0) - max(p[P_SLIDE] - slid, 0.0)


@njit(cache=True)
def substep(p, c, F, a, dofs, qadr, home, w):
    """One substep of one copy (``c`` its carry row, ``a`` its address row) under the tool
    force F (3, world); ``w`` its work arrays (``_work``).  Returns (x, y, z, u, v, h, speed)
    of the tool at the substep's start (u, v, h: in the plate's frame, h the height above
    its top).  mirrors: spatial_reference.substep."""
    J, X, A, tau, vel = w
    qpos = _view(a[A_QPOS], int(p[P_NQ]))
    qvel = _view(a[A_QVEL], int(p[P_NV]))
    qfrc = _view(a[A_QFRC], int(p[P_NV]))
    sx = _view(a[A_SITE_XPOS], 3 * int(p[P_NSITE]))
    sens = _view(a[A_SENSOR], int(p[P_NSENSOR]))
    _step1(a[A_MODEL], a[A_DATA])
    _jac_site(a[A_MODEL], a[A_DATA], J.ctypes.data, 0, np.int32(int(p[P_SITE])))
    vel[0], vel[1], vel[2] = _tool_velocity(J, qvel)
    s = 3 * int(p[P_SITE])
    x, y_, z = sx[s], sx[s + 1], sx[s + 2]
    u, v, h = _local(p, x, y_, z)
    latch = latch_after(p, c[SC_LATCH] != 0.0, u, v, h)
    c[SC_LATCH] = 1.0 if latch else 0.0
    controller(p, a, J, qpos, qvel, dofs, qadr, home, F, vel, tau, X, A)
    for i in range(dofs.shape[0]):
        qfrc[dofs[i]] = tau[i]
    c[SC_APPLIED_X], c[SC_APPLIED_Y], c[SC_APPLIED_Z] = F[0], F[1], F[2]
    _step2(a[A_MODEL], a[A_DATA])
    f = sens[int(p[P_TOUCH])]
    c[SC_FLOOR_FORCE] = f
    if p[P_TASK] == TASK_PLATE:
        if latch and f >= p[P_FTHR]:
            c[SC_HOLD] += 1.0
        else:
            c[SC_HOLD] = 0.0
    return x, y_, z, u, v, h, math.sqrt(vel[0] ** 2 + vel[1] ** 2 + vel[2] ** 2)


@njit(cache=True)
def _work(nv, n):
    """The work arrays of ``substep``: J with tau_posture below it, X (4 x nv), A (3 x 5),
    tau (n), v (3)."""
    return np.zeros((4, nv)), np.zeros((4, nv)), np.zeros((3, 5)), np.zeros(n), np.zeros(3)


@njit(cache=True)
def in_band(p, mean_force):
    """Surface task: a step's mean plate normal force lies in target_force x (1 +-
    force_tolerance).  mirrors: spatial_reference.in_band."""
    return p[P_TARGET] * (1.0 - p[P_TOL]) <= mean_force <= p[P_TARGET] * (1.0 + p[P_TOL])


@njit(cache=True)
def slide_after(p, slid, mean_force, path):
    """Surface task: the distance slid after a step whose plate normal force averaged
    ``mean_force`` over its substeps and whose tool moved ``path`` along the plate: more by
    ``path`` with the mean in the band (``in_band``), else back to 0.
    mirrors: spatial_reference.slide_after."""
    if in_band(p, mean_force):
        return slid + path
    return 0.0


@njit(cache=True)
def finish(p, c, a, w):
    """The kinematics of the state the step ends in (``mj_kinematics``, ``mj_comPos``: a
    fraction of a full ``mj_forward``); the tool's velocity into the carry, the latch
    updated.  Returns (x, y, z, u, v, h, speed).  mirrors: spatial_reference.finish."""
    J = w[0]
    qvel = _view(a[A_QVEL], int(p[P_NV]))
    sx = _view(a[A_SITE_XPOS], 3 * int(p[P_NSITE]))
    _kinematics(a[A_MODEL], a[A_DATA])
    _com_pos(a[A_MODEL], a[A_DATA])
    _jac_site(a[A_MODEL], a[A_DATA], J.ctypes.data, 0, np.int32(int(p[P_SITE])))
    vx, vy, vz = _tool_velocity(J, qvel)
    c[SC_VX], c[SC_VY], c[SC_VZ] = vx, vy, vz
    s = 3 * int(p[P_SITE])
    x, y, z = sx[s], sx[s + 1], sx[s + 2]
    u, v, h = _local(p, x, y, z)
    latch = latch_after(p, c[SC_LATCH] != 0.0, u, v, h)
    c[SC_LATCH] = 1.0 if latch else 0.0
    return x, y, z, u, v, h, math.sqrt(vx * vx + vy * vy + vz * vz)


@njit(cache=True)
def learning_step(p, c, F, a, dofs, qadr, home):
    """Hold the tool force F (3, world) for one step duration (the previous command for the
    first ``delay`` substeps).  Returns (reward, success, status).
    mirrors: spatial_reference.learning_step."""
    w = _work(int(p[P_NV]), dofs.shape[0])
    U = np.empty(3)
    U[0], U[1], U[2] = c[SC_CMD_X], c[SC_CMD_Y], c[SC_CMD_Z]
    c[SC_CMD_X], c[SC_CMD_Y], c[SC_CMD_Z] = F[0], F[1], F[2]
    nsub, n_delay = int(p[P_NSUB]), int(p[P_DELAY])
    vmax = p[P_VMAX]
    best = -np.inf
    success = False
    phi0 = first = 0.0
    slid = c[SC_SLID]
    force_sum, path, u0, v0 = 0.0, 0.0, 0.0, 0.0
    for j in range(nsub):
        if j == n_delay:
            U[0], U[1], U[2] = F[0], F[1], F[2]
        x, y, z, u, v, h, speed = substep(p, c, U, a, dofs, qadr, home, w)
        force_sum += c[SC_FLOOR_FORCE]
        if j == 0:
            phi0 = potential(p, x, y, z, h, slid)
            first = depth_term(p, c[SC_LATCH] != 0.0, u, v, h)
        else:
            best = max(best, depth_term(p, c[SC_LATCH] != 0.0, u, v, h))
            path += math.sqrt((u - u0) ** 2 + (v - v0) ** 2)
        u0, v0 = u, v
        if p[P_TASK] == TASK_PLATE and c[SC_HOLD] >= p[P_HOLD]:
            success = True
        if not speed <= vmax:
            return blown_reward(p, best, first), success, BLOWN_UP
    x, y, z, u, v, h, speed = finish(p, c, a, w)
    if not speed <= vmax:
        return blown_reward(p, best, first), success, BLOWN_UP
    best = max(best, depth_term(p, c[SC_LATCH] != 0.0, u, v, h))
    if p[P_TASK] == TASK_SURFACE:
        path += math.sqrt((u - u0) ** 2 + (v - v0) ** 2)
        c[SC_SLID] = slide_after(p, slid, force_sum / nsub, path)
        c[SC_LATCH] = 1.0 if in_band(p, force_sum / nsub) else 0.0  # surface: in band
        success = c[SC_SLID] >= p[P_SLIDE]
    bonus = p[P_BONUS] if success else 0.0
    if p[P_REWARD] == REWARD_PROGRESS:
        phi1 = potential(p, x, y, z, h, c[SC_SLID])
        return -STEP_COST + bonus + p[P_GAMMA] * phi1 - phi0, success, OK
    if p[P_TASK] == TASK_SURFACE:
        best += c[SC_SLID]
    return best + bonus, success, OK


@njit(cache=True, nogil=True)
def batch_step(P, C, F, A, dofs, qadr, home, active, reward, success, status):
    """``learning_step`` of every copy i with ``active[i]`` (its parameters ``P[i]``, carry
    ``C[i]``, force ``F[i]``, addresses ``A[i]``), in one call; it releases the GIL.  A copy
    not active is left as it is: reward 0, no success, status OK."""
    for i in range(P.shape[0]):
        if active[i]:
            r, s, st = learning_step(P[i], C[i], F[i], A[i], dofs, qadr, home)
            reward[i], success[i], status[i] = r, s, st
        else:
            reward[i], success[i], status[i] = 0.0, False, OK


SHARED_CHUNK = 1
"""copies a thread claims at a time when threads share a step (one is about 50 us)"""


@njit(cache=True, inline="always")
def _claims(P, C, F, A, dofs, qadr, home, active, reward, success, status, ctl, tag):
    # the chunks of the step tagged ``tag`` this thread claims, stepped as ``batch_step``
    n = P.shape[0]
    while True:
        k = claim(ctl, tag, n, SHARED_CHUNK)
        if k < 0:
            return
        end = min(k + SHARED_CHUNK, n)
        for i in range(k, end):
            if active[i]:
                r, s, st = learning_step(P[i], C[i], F[i], A[i], dofs, qadr, home)
                reward[i], success[i], status[i] = r, s, st
            else:
                reward[i], success[i], status[i] = 0.0, False, OK
        finished(ctl, end - k)


@njit(cache=True, nogil=True)
def batch_step_join(P, C, F, A, dofs, qadr, home, active, reward, success, status, ctl, tag):
    """``batch_step`` shared with the workers of ``ctl`` (``sim.sharing.Workers`` serving
    ``batch_serve`` on the same arrays): the calling thread, once it has opened the step
    tagged ``tag`` (``sharing.begin``), steps copies until none is left and returns once
    every copy is done.  Each copy is stepped by one thread: ``batch_step``'s result bit for
    bit."""
    _claims(P, C, F, A, dofs, qadr, home, active, reward, success, status, ctl, tag)
    wait_all(ctl, P.shape[0])


@njit(cache=True, nogil=True)
def batch_serve(P, C, F, A, dofs, qadr, home, active, reward, success, status, ctl):
    """A worker of ``batch_step_join``: waits for each step opened on ``ctl`` and steps
    copies of it, until told to stop (``sim.sharing``)."""
    tag = 0
    while True:
        tag = await_step(ctl, tag)
        if tag < 0:
            return
        _claims(P, C, F, A, dofs, qadr, home, active, reward, success, status, ctl, tag)


@njit(cache=True, nogil=True)
def batch_observe(P, C, A, dofs, qadr, out):
    """The observation of every copy into ``out`` (``layouts.spatial_obs``): q, dq, tool
    position and velocity, the wrist force and torque, the latch.
    mirrors: spatial_reference.observe."""
    n = dofs.shape[0]
    for i in range(P.shape[0]):
        p, c, a, o = P[i], C[i], A[i], out[i]
        qpos = _view(a[A_QPOS], int(p[P_NQ]))
        qvel = _view(a[A_QVEL], int(p[P_NV]))
        sx = _view(a[A_SITE_XPOS], 3 * int(p[P_NSITE]))
        sens = _view(a[A_SENSOR], int(p[P_NSENSOR]))
        for k in range(n):
            o[k] = qpos[qadr[k]]
            o[n + k] = qvel[dofs[k]]
        s, t = 3 * int(p[P_SITE]), 2 * n
        o[t], o[t + 1], o[t + 2] = sx[s], sx[s + 1], sx[s + 2]
        o[t + 3], o[t + 4], o[t + 5] = c[SC_VX], c[SC_VY], c[SC_VZ]
        f, tq = int(p[P_FADR]), int(p[P_TADR])
        for k in range(3):
            o[t + 6 + k] = sens[f + k]
            o[t + 9 + k] = sens[tq + k]
        o[t + 12] = c[SC_LATCH]


def compiled_in_digest() -> str:
    """The ``COMPILED_IN`` digest of the constants as they are now (first 16 hex of
    SHA-256)."""
    values = sorted((name, repr(value)) for name, value in globals().items()
                    if name.isupper() and name != "COMPILED_IN"
                    and isinstance(value, (bool, int, float, str, tuple)))
    return hashlib.sha256(repr(values).encode()).hexdigest()[:16]


if compiled_in_digest() != COMPILED_IN:
    raise ImportError(f"{__file__}: a constant compiled into the kernels changed (COMPILED_IN = "
                      f"{COMPILED_IN!r}); set COMPILED_IN = {compiled_in_digest()!r} in this "
                      "file, which also makes numba discard its cached kernels")
