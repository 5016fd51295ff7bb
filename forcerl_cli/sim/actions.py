"""The action set: directions of a constant Cartesian tool force (docs/model.md, "Actions").

Action a in 0..N-1 points the force at theta = (a - m) pi / m with m = (N - 1) / 2, so the
middle action pushes along +x and both end actions along -x.
"""

from __future__ import annotations

import math

import numpy as np

TWO_PI = 2.0 * math.pi


def action_angle(a: int, n_actions: int) -> float:
    """Force direction theta of action ``a`` [rad]; the middle action points along +x."""
    m = (n_actions - 1) / 2.0
    return (a - m) * math.pi / m


def action_force(force: float, a: int, n_actions: int, error_deg: float = 0.0) -> np.ndarray:
    """Commanded Cartesian tool force F_ctrl of action ``a``, shape (2,) [N].

    ``error_deg`` turns the applied direction (an actuation error, docs/perturbations.md).
    """
    theta = action_angle(a, n_actions) + math.radians(error_deg)
    return np.array([force * math.cos(theta), force * math.sin(theta)])


def nearest_action(angle_rad: float, n_actions: int) -> int:
    """The action whose direction is closest to ``angle_rad``."""
    m = (n_actions - 1) / 2.0
    wrapped = (angle_rad + math.pi) % TWO_PI - math.pi
    return int(min(n_actions - 1, max(0, round(wrapped * m / math.pi + m))))
