"""The two-stage wall: latch, penetration and the spring-damper contact force
(``docs/model.md``, section "The wall").

Physics only measures here; scoring (reward, success) lives in ``task.py``.

Geometry, normal along +x: stage 1 at x = x1 with an opening |y| < gap_half; the recess
floor (stage 2) at x = x2 > x1.  The returned force ``F_ext`` is the force the tool applies
to the wall (the listing's sign); the arm feels -J^T F_ext.

Perturbations (docs/perturbations.md): a tilted wall is the same wall in a frame
rotated by ``tilt`` about z at (x1, 0) (``to_wall_frame``): positions and velocities go in,
the force comes back rotated.  Wall friction adds, on every face in contact, a tangential
force mu F_n tanh(v_t / WALL_SLIP) along the sliding direction (the arm feels it against
the sliding, so its power is never positive).
"""

from __future__ import annotations

import math

import numpy as np

from forcerl_cli.config import WallParams

WALL_SLIP = 0.01
"""sliding speed over which the wall's Coulomb friction reaches mu F_n (tanh smoothing) [m/s]"""


def to_wall_frame(wall: WallParams, tilt: float, p: np.ndarray) -> np.ndarray:
    """A point (x, y) in the wall's frame: rotated by -tilt [rad] about (x1, 0).

    In this frame the wall is the untilted one; tilt 0 returns ``p`` itself.
    """
    if tilt == 0.0:
        return p
    c, s, dx = math.cos(tilt), math.sin(tilt), p[0] - wall.x1
    return np.array([wall.x1 + c * dx + s * p[1], -s * dx + c * p[1]])


def rotate(tilt: float, v: np.ndarray) -> np.ndarray:
    """A vector by +tilt [rad] (wall frame to world); tilt 0 returns ``v`` itself."""
    if tilt == 0.0:
        return v
    c, s = math.cos(tilt), math.sin(tilt)
    return np.array([c * v[0] - s * v[1], s * v[0] + c * v[1]])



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


def wall_force(wall: WallParams, p: np.ndarray, v: np.ndarray, in_recess: bool,
               tilt: float = 0.0, mu: float = 0.0) -> np.ndarray:
    """Force F_ext = (Fx, Fy) the tool applies to the wall, shape (2,) [N].

    Out of the recess the face is stage 1 (x1); in it, stage 2 (x2) and, with ``side_walls``,
    the side faces |y| = gap_half.  Never pulls.  ``tilt`` [rad] rotates the whole wall about
    (x1, 0) (``p`` is in world coordinates); ``mu`` adds Coulomb friction along each face
    (0: frictionless, the thesis).
    """
    if tilt != 0.0:
        c, s = math.cos(tilt), math.sin(tilt)
        pw = to_wall_frame(wall, tilt, p)
        vw = np.array([c * v[0] + s * v[1], -s * v[0] + c * v[1]])
        return rotate(tilt, wall_force(wall, pw, vw, in_recess, 0.0, mu))
    k, b = wall.stiffness, wall.damping
    if not in_recess:
        fx = face_force(k, b, p[0] - wall.x1, v[0])
        fy = mu * fx * math.tanh(v[1] / WALL_SLIP) if mu > 0.0 and fx > 0.0 else 0.0
        return np.array([fx, fy])
    fx = face_force(k, b, p[0] - wall.x2, v[0])
    fy = mu * fx * math.tanh(v[1] / WALL_SLIP) if mu > 0.0 and fx > 0.0 else 0.0
    if wall.side_walls:
        side = 1.0 if p[1] >= 0.0 else -1.0
        fn = face_force(k, b, abs(p[1]) - wall.gap_half, side * v[1])
        fy += side * fn
        if mu > 0.0 and fn > 0.0:
            fx += mu * fn * math.tanh(v[0] / WALL_SLIP)
    return np.array([fx, fy])


def pressing_stage2(wall: WallParams, p: np.ndarray, in_recess: bool) -> bool:
    """The tool is in the recess and pressing its floor: x > x2 and |y| < gap_half."""
    return bool(in_recess and p[0] > wall.x2 and abs(p[1]) < wall.gap_half)
