"""The spatial arm's substep and learning step in plain Python with MuJoCo's Python API, the
readable reference of ``sim.spatial_kernels`` (``docs/spatial.md``).

``tests/test_spatial_physics.py`` runs both from one state and checks that they agree.  The
quantities are named as in the thesis: q, dq the arm's joint angles and speeds, J the tool's
Jacobian, M the joint-space mass matrix, tau the joint torques, F the commanded tool force.
``p`` is a copy's packed parameters (``sim.spatial.pack``) and ``carry`` its row of
``layouts.SPATIAL_CARRY``; the model and data are MuJoCo's.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np

from forcerl_cli.sim import spatial_kernels as sk
from forcerl_cli.sim.layouts import BLOWN_UP, OK, SPATIAL_CARRY


class Copy:
    """One copy of the arm for the reference: its model, data, parameters, carry and the
    arm's dof and qpos addresses and posture."""

    def __init__(self, m: mujoco.MjModel, d: mujoco.MjData, p: np.ndarray, carry: np.ndarray,
                 dofs: np.ndarray, qadr: np.ndarray, home: np.ndarray):
        self.m, self.d, self.p, self.carry = m, d, p, carry
        self.dofs, self.qadr, self.home = dofs, qadr, home
        self.site = int(p[sk.P_SITE])

    def __getitem__(self, name: str) -> float:
        return float(self.carry[SPATIAL_CARRY.index(name)])

    def __setitem__(self, name: str, value: float) -> None:
        self.carry[SPATIAL_CARRY.index(name)] = value


def jacobian(c: Copy) -> np.ndarray:
    """J (3 x nv): the tool site's position Jacobian at the current kinematics."""
    J = np.zeros((3, c.m.nv))
    mujoco.mj_jacSite(c.m, c.d, J, None, c.site)
    return J


def controller(c: Copy, J: np.ndarray, F: np.ndarray, v: np.ndarray) -> np.ndarray:
    """tau (the arm's dofs) = J^T (F - D v) + N^T tau_posture, with
    N^T = I - J^T Lambda J M^-1, Lambda = (J M^-1 J^T + lambda I)^-1 and
    tau_posture = -K_posture (q - q_home) - D_posture dq (zero on dofs not of the arm)."""
    p, m, d = c.p, c.m, c.d
    q, dq = d.qpos[c.qadr], d.qvel[c.dofs]
    tau_posture = np.zeros(m.nv)
    tau_posture[c.dofs] = -p[sk.P_KP] * (q - c.home) - p[sk.P_KD] * dq
    Minv_JT = np.zeros((3, m.nv))
    mujoco.mj_solveM(m, d, Minv_JT, J)  # rows: M^-1 J^T
    Minv_tau = np.zeros((1, m.nv))
    mujoco.mj_solveM(m, d, Minv_tau, tau_posture[None, :])
    Lambda_inv = J @ Minv_JT.T + p[sk.P_LAMBDA] * np.eye(3)
    z = np.linalg.solve(Lambda_inv, J @ Minv_tau[0])  # Lambda J M^-1 tau_posture
    tau = J.T @ (F - p[sk.P_DX] * v - z) + tau_posture
    return tau[c.dofs]


def plate_frame(p: np.ndarray, x: np.ndarray) -> tuple[float, float, float]:
    """The tool's centre ``x`` in the plate's frame: (u, v, height above the top)."""
    R = p[sk.P_R:sk.P_R + 9].reshape(3, 3)
    u, v, h = R.T @ (x - p[sk.P_PX:sk.P_PZ + 1])
    return float(u), float(v), float(h)


def inside_opening(p: np.ndarray, u: float, v: float) -> bool:
    return abs(u - p[sk.P_U]) < p[sk.P_HALF] and abs(v - p[sk.P_V]) < p[sk.P_HALF]


def latch_after(p: np.ndarray, latch: bool, u: float, v: float, h: float) -> bool:
    """Set below the plate's top inside the opening's footprint, cleared above the top."""
    if h >= 0.0:
        return False
    if p[sk.P_TASK] == sk.TASK_PLATE and inside_opening(p, u, v):
        return True
    return latch


def depth_term(p: np.ndarray, latch: bool, u: float, v: float, h: float) -> float:
    """The depth below the plate's top, counted beyond -tool_radius only while latched or
    inside the opening's footprint."""
    if p[sk.P_TASK] == sk.TASK_PLATE and (latch or inside_opening(p, u, v)):
        return -h
    return min(-h, -p[sk.P_RADIUS])


def potential(p: np.ndarray, x: np.ndarray, h: float, slid: float) -> float:
    """Phi: minus the distance to the floor's centre (plate); minus the height above
    contact and the distance still to slide (surface)."""
    if p[sk.P_TASK] == sk.TASK_PLATE:
        return -float(np.linalg.norm(x - p[sk.P_GX:sk.P_GZ + 1]))
    return -max(h - p[sk.P_RADIUS], 0.0) - max(p[sk.P_SLIDE] - slid, 0.0)


def substep(c: Copy, F: np.ndarray) -> tuple[np.ndarray, tuple[float, float, float], float]:
    """One substep under the tool force F: returns the tool's position, its plate-frame
    coordinates and its speed, at the substep's start."""
    p, m, d = c.p, c.m, c.d
    mujoco.mj_step1(m, d)
    J = jacobian(c)
    v = J @ d.qvel
    x = d.site_xpos[c.site].copy()
    u, w, h = plate_frame(p, x)
    latch = latch_after(p, c["latch"] != 0.0, u, w, h)
    c["latch"] = float(latch)
    d.qfrc_applied[c.dofs] = controller(c, J, F, v)
    c["applied_x"], c["applied_y"], c["applied_z"] = F
    mujoco.mj_step2(m, d)
    f = float(d.sensordata[int(p[sk.P_TOUCH])])  # the floor's normal force
    c["floor_force"] = f
    if p[sk.P_TASK] == sk.TASK_PLATE:
        c["hold"] = c["hold"] + 1.0 if latch and f >= p[sk.P_FTHR] else 0.0
    return x, (u, w, h), math.sqrt(v @ v)


def in_band(p: np.ndarray, mean_force: float) -> bool:
    """Surface task: a step's mean plate force lies in target_force x (1 +- tolerance)."""
    target, tol = p[sk.P_TARGET], p[sk.P_TOL]
    return bool(target * (1.0 - tol) <= mean_force <= target * (1.0 + tol))


def slide_after(p: np.ndarray, slid: float, mean_force: float, path: float) -> float:
    """Surface task: the distance slid after a step of mean plate force ``mean_force`` and
    path ``path`` along the plate: more by ``path`` with the mean in the band, else 0."""
    return slid + path if in_band(p, mean_force) else 0.0


def finish(c: Copy) -> tuple[np.ndarray, tuple[float, float, float], float]:
    """The kinematics of the state the step ends in (its sensors and contacts stay those of
    the last substep): the tool's velocity kept, the latch updated."""
    p, m, d = c.p, c.m, c.d
    mujoco.mj_kinematics(m, d)
    mujoco.mj_comPos(m, d)
    v = jacobian(c) @ d.qvel
    c["vx"], c["vy"], c["vz"] = v
    x = d.site_xpos[c.site].copy()
    u, w, h = plate_frame(p, x)
    c["latch"] = float(latch_after(p, c["latch"] != 0.0, u, w, h))
    return x, (u, w, h), math.sqrt(v @ v)


def blown_reward(p: np.ndarray, best: float, first: float) -> float:
    """A step that blows up pays, under progress, the value of never succeeding,
    -STEP_COST / (1 - gamma); under depth, its best depth so far (the first substep's when it
    blows up at once)."""
    if p[sk.P_REWARD] == sk.REWARD_PROGRESS:
        return -sk.STEP_COST / (1.0 - p[sk.P_GAMMA])
    return best if best > -math.inf else first


def learning_step(c: Copy, F: np.ndarray) -> tuple[float, bool, int]:
    """Hold F for one step duration (the previous command for the first ``delay``
    substeps): (reward, success, status)."""
    p = c.p
    applied = np.array([c["cmd_x"], c["cmd_y"], c["cmd_z"]])
    c["cmd_x"], c["cmd_y"], c["cmd_z"] = F
    best, success, phi0, first = -math.inf, False, 0.0, 0.0
    slid, forces, plane = c["slid"], [], []  # plane: the tool's (u, v) on the plate
    for j in range(int(p[sk.P_NSUB])):
        if j == int(p[sk.P_DELAY]):
            applied = np.array(F, dtype=np.float64)
        x, (u, w, h), speed = substep(c, applied)
        forces.append(c["floor_force"])
        plane.append((u, w))
        if j == 0:
            phi0 = potential(p, x, h, slid)
            first = depth_term(p, c["latch"] != 0.0, u, w, h)
        else:
            best = max(best, depth_term(p, c["latch"] != 0.0, u, w, h))
        if p[sk.P_TASK] == sk.TASK_PLATE and c["hold"] >= p[sk.P_HOLD]:
            success = True
        if not speed <= p[sk.P_VMAX]:
            return blown_reward(p, best, first), success, BLOWN_UP
    x, (u, w, h), speed = finish(c)
    if not speed <= p[sk.P_VMAX]:
        return blown_reward(p, best, first), success, BLOWN_UP
    best = max(best, depth_term(p, c["latch"] != 0.0, u, w, h))
    if p[sk.P_TASK] == sk.TASK_SURFACE:
        plane.append((u, w))
        path = sum(math.dist(a, b) for a, b in zip(plane, plane[1:], strict=False))
        c["slid"] = slide_after(p, slid, sum(forces) / len(forces), path)
        c["latch"] = float(in_band(p, sum(forces) / len(forces)))  # surface: in band
        success = c["slid"] >= p[sk.P_SLIDE]
    bonus = p[sk.P_BONUS] if success else 0.0
    if p[sk.P_REWARD] == sk.REWARD_PROGRESS:
        phi1 = potential(p, x, h, c["slid"])
        return -sk.STEP_COST + bonus + p[sk.P_GAMMA] * phi1 - phi0, success, OK
    if p[sk.P_TASK] == sk.TASK_SURFACE:
        best += c["slid"]
    return best + bonus, success, OK


def observe(c: Copy) -> np.ndarray:
    """The observation (``layouts.spatial_obs``): q, dq, tool position and velocity, wrist
    force and torque, latch."""
    d, p = c.d, c.p
    fa, ta = int(p[sk.P_FADR]), int(p[sk.P_TADR])
    return np.concatenate([d.qpos[c.qadr], d.qvel[c.dofs], d.site_xpos[c.site],
                           [c["vx"], c["vy"], c["vz"]], d.sensordata[fa:fa + 3],
                           d.sensordata[ta:ta + 3], [c["latch"]]])
