"""The spatial table's learning task: its states, the 3-D tool-position grid
(``ToolGrid``), and its update rule (``q_update``), for ``learners.spatial_table`` and the
memory estimate (``io.resources``).

The state is the tool's bin in a grid of cubes of side ``learning.tool_bin_width``, on the
surface task with ``learning.slide_bins`` k > 1 the bin of the distance slid so far (k equal
bins over [0, ``scene.slide_distance``]: the carry's counter the success test uses, whose
reaching the end is success), and the latch (2).  The grid covers the box around the
scene's start box and the plate (its tilt, the recess below it and the ranges of the pose
perturbations included; for the surface task the slide beyond the plate's edge), widened by
``GRID_MARGIN_BINS`` bins and the tool radius on every side; a tool outside it falls in the
nearest edge bin.  Its lower corner is moved by ``U w`` per axis, ``U ~ U(0, 1)`` from a
generator seeded by ``seed`` alone (not the training stream), as the planar tool-position
grid is, so the bin lines fall at a random place relative to the plate and its opening.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from forcerl_cli.config.spatial import SpatialConfig

GRID_MARGIN_BINS = 2
GRID_SEED_TAG = 0x7003


@dataclass(frozen=True)
class ToolGrid:
    """The table's tool-position bins (module docstring): ``index`` of a tool position, the
    distance slid and the latch is ``(((ix * ny + iy) * nz + iz) * k + islide) * 2 + latch``
    (k = ``slide_bins``; with k = 1 the slide drops out)."""

    origin: tuple[float, float, float]
    width: float
    shape: tuple[int, int, int]
    slide_bins: int = 1
    slide_width: float = 1.0
    """the width [m] of a slide bin: scene.slide_distance / slide_bins"""

    @classmethod
    def of(cls, cfg: SpatialConfig) -> ToolGrid:
        lo, hi = grid_box(cfg)
        w = cfg.learning.tool_bin_width
        u = np.random.Generator(np.random.PCG64([cfg.seed, GRID_SEED_TAG])).random(3)
        origin = lo - u * w
        shape = np.ceil((hi - origin) / w).astype(np.int64)
        k = cfg.learning.slide_bins
        return cls(tuple(float(v) for v in origin), w, tuple(int(v) for v in shape), k,
                   cfg.scene.slide_distance / k)

    @property
    def n_states(self) -> int:
        nx, ny, nz = self.shape
        return nx * ny * nz * self.slide_bins * 2

    def index(self, pos: np.ndarray, latch: np.ndarray,
              slid: np.ndarray | None = None) -> np.ndarray:
        """State indices of tool positions ``pos`` (n, 3) [m], latches (n,) and distances
        slid (n,) [m] (read with ``slide_bins`` > 1 only; beyond the last bin: the last)."""
        cell = np.floor((pos - np.asarray(self.origin)) / self.width)
        cell = np.clip(cell, 0, np.asarray(self.shape) - 1).astype(np.int64)
        _, ny, nz = self.shape
        flat = (cell[:, 0] * ny + cell[:, 1]) * nz + cell[:, 2]
        if self.slide_bins > 1:
            assert slid is not None, "slide_bins > 1: the distance slid is part of the state"
            k = np.floor(np.asarray(slid, np.float64) / self.slide_width)
            flat = flat * self.slide_bins + np.clip(k, 0, self.slide_bins - 1).astype(np.int64)
        return flat * 2 + (np.asarray(latch) > 0.5).astype(np.int64)


def grid_box(cfg: SpatialConfig) -> tuple[np.ndarray, np.ndarray]:
    """Lower and upper corner [m] of the box the grid covers (module docstring)."""
    sc, pt = cfg.scene, cfg.perturbation
    start = np.array([sc.start_x, sc.start_y, sc.start_z])
    half = np.array([sc.start_half_x, sc.start_half_y, sc.start_half_z])
    plate = np.array([sc.plate_x, sc.plate_y, sc.plate_z])
    h = sc.plate_size / 2
    tilt = [max(abs(math.radians(a + e)) for e in (f.lo, f.hi))
            for a, f in ((sc.plate_tilt_x, pt.plate_tilt_x), (sc.plate_tilt_y, pt.plate_tilt_y))]
    dz = h * (math.sin(tilt[0]) + math.sin(tilt[1]))
    below = sc.recess_depth + sc.plate_thickness if sc.task == "plate" else sc.plate_thickness
    shift = np.array([max(abs(pt.plate_shift_x.lo), abs(pt.plate_shift_x.hi)),
                      max(abs(pt.plate_shift_y.lo), abs(pt.plate_shift_y.hi)), 0.0])
    shift += max(abs(pt.plate_offset.lo), abs(pt.plate_offset.hi))
    if sc.task == "surface":
        h += sc.slide_distance
    plate_lo = plate - np.array([h, h, dz + below]) - shift
    plate_hi = plate + np.array([h, h, dz]) + shift
    margin = GRID_MARGIN_BINS * cfg.learning.tool_bin_width + sc.tool_radius
    return (np.minimum(start - half, plate_lo) - margin,
            np.maximum(start + half, plate_hi) + margin)


def table_shape(cfg: SpatialConfig) -> tuple[int, ...]:
    """(nx, ny, nz, latch 2, n_actions), with ``learning.slide_bins`` k > 1 (nx, ny, nz, k,
    latch 2, n_actions)."""
    k = cfg.learning.slide_bins
    return (*ToolGrid.of(cfg).shape, *((k,) if k > 1 else ()), 2, cfg.control.n_actions)


def q_update(cfg: SpatialConfig, Q: np.ndarray, visits: np.ndarray, guide: np.ndarray,
             s: int, a: int, r: float, s_next: int, success: bool) -> None:
    """One Q-learning update (the planar table's rule, ``kernels.q_update``): the success
    transition by ``learning.terminal`` (skip: none; terminal: target r; absorb: target
    r / (1 - gamma)), else r + gamma max Q(s'); the rate by ``learning.learning_rate``."""
    lr = cfg.learning
    if success and lr.terminal == "skip":
        return
    if success:
        target = r if lr.terminal == "terminal" else r / (1.0 - lr.gamma)
    else:
        target = r + lr.gamma * Q[s_next].max()
    visits[s, a] += 1
    n = visits[s, a]
    alpha = lr.alpha
    if lr.learning_rate == "mean" or (lr.learning_rate == "count" and 1.0 / n > alpha):
        alpha = 1.0 / n
    Q[s, a] = (1.0 - alpha) * Q[s, a] + alpha * target
    guide[s] = int(np.argmax(Q[s]))
