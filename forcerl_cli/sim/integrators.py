"""Generic fixed-step integrators for second-order systems ddq = f(q, dq, u).

They know nothing of the arm: ``f`` is passed in, the input ``u`` is explicit, and any
state size works.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

Accel = Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]


def semi_implicit_euler_step(
    f: Accel, q: np.ndarray, dq: np.ndarray, u: np.ndarray, dt: float
) -> tuple[np.ndarray, np.ndarray]:
    """Symplectic Euler: dq <- dq + dt f(q, dq, u), then q <- q + dt dq (the new dq)."""
    dq_next = dq + dt * f(q, dq, u)
    return q + dt * dq_next, dq_next


def rk4_step(
    f: Accel, q: np.ndarray, dq: np.ndarray, u: np.ndarray, dt: float
) -> tuple[np.ndarray, np.ndarray]:
    """Classical 4th-order Runge-Kutta on the state (q, dq), ``u`` held over the step."""
    k1q, k1v = dq, f(q, dq, u)
    k2q, k2v = dq + 0.5 * dt * k1v, f(q + 0.5 * dt * k1q, dq + 0.5 * dt * k1v, u)
    k3q, k3v = dq + 0.5 * dt * k2v, f(q + 0.5 * dt * k2q, dq + 0.5 * dt * k2v, u)
    k4q, k4v = dq + dt * k3v, f(q + dt * k3q, dq + dt * k3v, u)
    q_next = q + dt / 6.0 * (k1q + 2 * k2q + 2 * k3q + k4q)
    dq_next = dq + dt / 6.0 * (k1v + 2 * k2v + 2 * k3v + k4v)
    return q_next, dq_next


INTEGRATORS = {"semi_implicit_euler": semi_implicit_euler_step, "rk4": rk4_step}
