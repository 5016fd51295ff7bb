"""The 2-link planar elbow manipulator: readable reference dynamics
(``docs/model.md``, section "The arm").

This module is the specification in matrix form; ``kernels.py`` holds the fused, compiled
version of the same equations and is tested against these functions.

Equation of motion (thesis eq. 3.1 / 5.1), joint space::

    D(q) ddq + C(q, dq) dq + B dq + Fc sign(dq) + g(q) = tau - J(q)^T F_ext

=========  =====================================================  ========
symbol     meaning                                                unit
=========  =====================================================  ========
q          joint angles (q1 from the x axis, q2 relative to link 1) rad
dq, ddq    joint velocities and accelerations                     rad/s, rad/s^2
tau        joint torques, here tau = J^T F_ctrl                   N m
F_ext      force the tool applies to the wall (see "The wall")    N
=========  =====================================================  ========

All functions take ``arm`` (a ``config.ArmParams``) and return numpy float64 arrays.
"""

from __future__ import annotations

import numpy as np

from forcerl_cli.config import ArmParams
from forcerl_cli.errors import ForcerlError

# Width of the smooth sign used for Coulomb friction: tanh(dq / COULOMB_SMOOTHING) [rad/s].
COULOMB_SMOOTHING = 1e-3


def mass_matrix(arm: ArmParams, q: np.ndarray) -> np.ndarray:
    """Inertia matrix D(q) with the rotor inertias on the diagonal, shape (2, 2) [kg m^2].

    D11 = m1 lc1^2 + m2 (l1^2 + lc2^2 + 2 l1 lc2 cos q2) + I1 + I2 + J1
    D12 = D21 = m2 (lc2^2 + l1 lc2 cos q2) + I2
    D22 = m2 lc2^2 + I2 + J2
    (the listing's ``d_computation_fnc.m`` plus the rotor inertias of eq. 3.1).
    """
    a = arm
    c2 = np.cos(q[1])
    d11 = a.m1 * a.lc1**2 + a.m2 * (a.l1**2 + a.lc2**2 + 2 * a.l1 * a.lc2 * c2) + a.I1 + a.I2
    d12 = a.m2 * (a.lc2**2 + a.l1 * a.lc2 * c2) + a.I2
    d22 = a.m2 * a.lc2**2 + a.I2
    return np.array([[d11 + a.J1, d12], [d12, d22 + a.J2]])


def coriolis_matrix(arm: ArmParams, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
    """Coriolis and centripetal matrix C(q, dq), shape (2, 2) [kg m^2/s].

    h = -m2 l1 lc2 sin q2;  C = [[h dq2, h (dq1 + dq2)], [-h dq1, 0]]  (``c_computation_fnc.m``).
    """
    h = -arm.m2 * arm.l1 * arm.lc2 * np.sin(q[1])
    return np.array([[h * dq[1], h * (dq[0] + dq[1])], [-h * dq[0], 0.0]])


def gravity_vector(arm: ArmParams, q: np.ndarray) -> np.ndarray:
    """Gravity torques g(q), shape (2,) [N m] (``g_computation_fnc.m``; zero by default)."""
    a = arm
    c1, c12 = np.cos(q[0]), np.cos(q[0] + q[1])
    g2 = a.m2 * a.lc2 * c12 * a.gravity
    return np.array([((a.m1 * a.lc1 + a.m2 * a.l1) * c1) * a.gravity + g2, g2])


def friction_torque(arm: ArmParams, dq: np.ndarray) -> np.ndarray:
    """Viscous plus smoothed Coulomb friction B dq + Fc tanh(dq / 1e-3), shape (2,) [N m]."""
    B = np.array([arm.B1, arm.B2])
    Fc = np.array([arm.Fc1, arm.Fc2])
    return B * dq + Fc * np.tanh(dq / COULOMB_SMOOTHING)


def forward_kinematics(arm: ArmParams, q: np.ndarray) -> np.ndarray:
    """Tool-tip position p = (l1 cos q1 + l2 cos(q1+q2), l1 sin q1 + l2 sin(q1+q2)) [m]."""
    return np.array([
        arm.l1 * np.cos(q[0]) + arm.l2 * np.cos(q[0] + q[1]),
        arm.l1 * np.sin(q[0]) + arm.l2 * np.sin(q[0] + q[1]),
    ])


def jacobian(arm: ArmParams, q: np.ndarray) -> np.ndarray:
    """Tool Jacobian J(q) = dp/dq, shape (2, 2) [m/rad] (``j_computation_fnc.m``)."""
    s1, c1 = np.sin(q[0]), np.cos(q[0])
    s12, c12 = np.sin(q[0] + q[1]), np.cos(q[0] + q[1])
    return np.array([
        [-arm.l1 * s1 - arm.l2 * s12, -arm.l2 * s12],
        [arm.l1 * c1 + arm.l2 * c12, arm.l2 * c12],
    ])


def inverse_kinematics(arm: ArmParams, p: np.ndarray) -> np.ndarray:
    """Joint angles (elbow-down branch, q2 >= 0) that put the tool tip at ``p`` [rad].

    Raises ``ForcerlError`` for a point outside the annulus |l1 - l2| <= |p| <= l1 + l2
    (the listing returned the sentinel 555 instead).
    """
    x, y = float(p[0]), float(p[1])
    cos_q2 = (x * x + y * y - arm.l1**2 - arm.l2**2) / (2 * arm.l1 * arm.l2)
    if abs(cos_q2) > 1.0:
        raise ForcerlError(
            f"inverse_kinematics: point ({x:g}, {y:g}) m is out of reach; the tool reaches "
            f"{abs(arm.l1 - arm.l2):g} m to {arm.l1 + arm.l2:g} m from the base"
        )
    q2 = np.arctan2(np.sqrt(1.0 - cos_q2**2), cos_q2)
    q1 = np.arctan2(y, x) - np.arctan2(arm.l2 * np.sin(q2), arm.l1 + arm.l2 * np.cos(q2))
    return np.array([q1, q2])


def forward_dynamics(
    arm: ArmParams, q: np.ndarray, dq: np.ndarray, tau: np.ndarray
) -> np.ndarray:
    """Joint accelerations ddq = D^-1 (tau - C dq - B dq - Fc sign(dq) - g), shape (2,).

    ``tau`` is the total joint torque, the contact term -J^T F_ext included.
    """
    rhs = tau - coriolis_matrix(arm, q, dq) @ dq - friction_torque(arm, dq) - gravity_vector(arm, q)
    return np.linalg.solve(mass_matrix(arm, q), rhs)


def kinetic_energy(arm: ArmParams, q: np.ndarray, dq: np.ndarray) -> float:
    """T = 1/2 dq^T D(q) dq [J]."""
    return 0.5 * float(dq @ mass_matrix(arm, q) @ dq)
