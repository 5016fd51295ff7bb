"""The two-stage wall: latch, penetration and the spring-damper contact force
(``docs/model.md``, section "The wall").

Physics only measures here; scoring (reward, success) lives in ``task.py``.

Geometry, normal along +x: stage 1 at x = x1 with an opening |y| < gap_half; the recess
floor (stage 2) at x = x2 > x1.  The returned force ``F_ext`` is the force the tool applies
to the wall (the listing's sign); the arm feels -J^T F_ext.
"""

from __future__ import annotations

import numpy as np

from forcerl_cli.config import WallParams


def update_latch(wall: WallParams, p: np.ndarray, in_recess: bool) -> bool:
    """In-recess latch at the start of a substep (the listing's ``wall_model_active``).

    Entered when x > x1 and |y| < gap_half; left when x <= x1; otherwise kept.
    """
    if p[0] <= wall.x1:
        return False
    if abs(p[1]) < wall.gap_half:
        return True
    return in_recess


def face_force(k: float, b: float, d: float, v_n: float) -> float:
    """Normal force of one face: k d + b v_n while compressing (v_n > 0), else k d; 0 if d <= 0.

    d : penetration along the face normal [m];  v_n : tool speed into the face [m/s].
    """
    if d <= 0.0:
        return 0.0
    return k * d + (b * v_n if v_n > 0.0 else 0.0)


def wall_force(wall: WallParams, p: np.ndarray, v: np.ndarray, in_recess: bool) -> np.ndarray:
    """Force F_ext = (Fx, Fy) the tool applies to the wall, shape (2,) [N].

    Out of the recess the face is stage 1 (x1); in it, stage 2 (x2) and, with ``side_walls``,
    the side faces |y| = gap_half.  Frictionless: no tangential force.  Never pulls.
    """
    k, b = wall.stiffness, wall.damping
    if not in_recess:
        return np.array([face_force(k, b, p[0] - wall.x1, v[0]), 0.0])
    fx = face_force(k, b, p[0] - wall.x2, v[0])
    fy = 0.0
    if wall.side_walls:
        side = 1.0 if p[1] >= 0.0 else -1.0
        fy = side * face_force(k, b, abs(p[1]) - wall.gap_half, side * v[1])
    return np.array([fx, fy])


def pressing_stage2(wall: WallParams, p: np.ndarray, in_recess: bool) -> bool:
    """The tool is in the recess and pressing its floor: x > x2 and |y| < gap_half."""
    return bool(in_recess and p[0] > wall.x2 and abs(p[1]) < wall.gap_half)
