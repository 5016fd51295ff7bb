"""A light numpy raster of the arm and the two-stage wall, for ``render_mode="rgb_array"``.

No plotting library: segments are stamped as discs on a white canvas.  World x points
right, y up; the base (joint 1) sits at the canvas centre and the canvas spans the reach.
"""

from __future__ import annotations

import numpy as np

from forcerl_cli.config import ExperimentConfig

SIZE = 256  # canvas side [px]
ARM = (40, 70, 160)
TOOL = (220, 60, 40)
WALL = (90, 90, 90)
RECESS = (150, 150, 150)


def _stamp(img: np.ndarray, pts: np.ndarray, radius: int, colour: tuple[int, int, int]) -> None:
    """Discs of ``radius`` px at the pixel points ``pts`` (n, 2) as (column, row)."""
    r = np.arange(-radius, radius + 1)
    dy, dx = np.meshgrid(r, r, indexing="ij")
    disc = dx * dx + dy * dy <= radius * radius
    cols = (pts[:, 0, None] + dx[disc][None, :]).ravel()
    rows = (pts[:, 1, None] + dy[disc][None, :]).ravel()
    keep = (cols >= 0) & (cols < img.shape[1]) & (rows >= 0) & (rows < img.shape[0])
    img[rows[keep], cols[keep]] = colour


def draw(cfg: ExperimentConfig, q1: float, q2: float, in_recess: bool) -> np.ndarray:
    """RGB image (SIZE, SIZE, 3) uint8 of the arm at (q1, q2) [rad] in front of the wall."""
    a, w = cfg.arm, cfg.wall
    span = 1.1 * a.reach  # metres from the centre to the canvas edge
    scale = (SIZE / 2) / span  # [px/m]

    def px(x: np.ndarray, y: np.ndarray) -> np.ndarray:
        cols = np.round(SIZE / 2 + x * scale).astype(np.int64)
        rows = np.round(SIZE / 2 - y * scale).astype(np.int64)
        return np.stack([cols, rows], axis=-1)

    def segment(p0: tuple[float, float], p1: tuple[float, float], radius: int,
                colour: tuple[int, int, int]) -> None:
        n = max(2, int(np.hypot(p1[0] - p0[0], p1[1] - p0[1]) * scale) + 1)
        t = np.linspace(0.0, 1.0, n)
        _stamp(img, px(p0[0] + t * (p1[0] - p0[0]), p0[1] + t * (p1[1] - p0[1])), radius,
               colour)

    img = np.full((SIZE, SIZE, 3), 255, np.uint8)
    far = span
    # stage 1: the face x = x1 outside the opening |y| < gap_half; stage 2: the floor x = x2
    segment((w.x1, w.gap_half), (w.x1, far), 2, WALL)
    segment((w.x1, -w.gap_half), (w.x1, -far), 2, WALL)
    segment((w.x1, w.gap_half), (w.x2, w.gap_half), 1, RECESS if w.side_walls else WALL)
    segment((w.x1, -w.gap_half), (w.x2, -w.gap_half), 1, RECESS if w.side_walls else WALL)
    segment((w.x2, -w.gap_half), (w.x2, w.gap_half), 2, TOOL if in_recess else WALL)
    elbow = (a.l1 * np.cos(q1), a.l1 * np.sin(q1))
    tool = (elbow[0] + a.l2 * np.cos(q1 + q2), elbow[1] + a.l2 * np.sin(q1 + q2))
    segment((0.0, 0.0), elbow, 3, ARM)
    segment(elbow, tool, 3, ARM)
    _stamp(img, px(np.array([0.0]), np.array([0.0])), 5, WALL)
    _stamp(img, px(np.array([tool[0]]), np.array([tool[1]])), 4, TOOL)
    return img
