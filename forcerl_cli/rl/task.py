"""The learning task: discrete states, force-direction actions, reward and success.

The task only scores and discretises; forces come from ``contact.py``.

=====================  ======================================================
quantity               definition (``docs/model.md``, "The learning task")
=====================  ======================================================
state                  (bin(q1), bin(q2)[, vbin(dq1), vbin(dq2)])
bin(q)                 floor(((q + pi) mod 2 pi) / (2 pi / n_bins))
state tool_position    (gbin(x), gbin(y)[, ...]), (x, y) = fk(q)
gbin(v)                floor((v - origin) / tool_bin_width), clamped
action a in 0..N-1     theta = (a - m) pi / m, m = (N - 1) / 2
F_ctrl                 |F| (cos theta, sin theta)
reward of a step       largest tool x over its substeps [m]
learning reward        reward + success_bonus on a success step
success                pressing stage 2 for more than ``success_hold``
=====================  ======================================================
"""

from __future__ import annotations

import math

import numpy as np

from forcerl_cli.config import ExperimentConfig
from forcerl_cli.sim.contact import to_wall_frame
from forcerl_cli.sim.model import forward_kinematics

TWO_PI = 2.0 * math.pi


def angle_bin(q: float, n_bins: int) -> int:
    """Bin of a joint angle over a full turn; q = 0 falls in bin n_bins // 2 for odd n."""
    w = (q + math.pi) - TWO_PI * math.floor((q + math.pi) / TWO_PI)
    return min(n_bins - 1, int(w / (TWO_PI / n_bins)))


def velocity_bin(dq: float, n_bins: int, limit: float) -> int:
    """Bin of a joint velocity over [-limit, limit], clamped to the end bins."""
    b = int(math.floor((dq + limit) / (2.0 * limit / n_bins)))
    return min(n_bins - 1, max(0, b))


def grid_bin(v: float, origin: float, width: float, n_bins: int) -> int:
    """Bin of a coordinate on a grid starting at ``origin`` [m], clamped to the end bins."""
    return min(n_bins - 1, max(0, int(math.floor((v - origin) / width))))


def state_index(cfg: ExperimentConfig, q: np.ndarray, dq: np.ndarray) -> int:
    """Flat index of the discrete state into a Q-table of shape (n_states, n_actions)."""
    lr, n = cfg.learning, cfg.position_bins
    if lr.state == "tool_position":
        x, y = forward_kinematics(cfg.arm, q)
        x0, y0 = cfg.tool_grid_origin
        s = grid_bin(x, x0, lr.tool_bin_width, n) * n + grid_bin(y, y0, lr.tool_bin_width, n)
    else:
        s = angle_bin(q[0], n) * n + angle_bin(q[1], n)
    if lr.velocity_bins:
        nv = lr.velocity_bins
        s = (s * nv + velocity_bin(dq[0], nv, lr.velocity_limit)) * nv
        s += velocity_bin(dq[1], nv, lr.velocity_limit)
    return s


def sample_start(cfg: ExperimentConfig, rng: np.random.Generator) -> np.ndarray:
    """Random start angles: q1, q2 = pi - 2 pi U until tool x lies in [start_x_min, x1)
    (x1 in the frame of a tilted wall).

    Draws two uniforms per try, q1 first (the kernels use the same order).
    """
    tilt = math.radians(cfg.perturbation.wall_tilt.lo)
    for _ in range(1_000_000):  # kernels.MAX_START_TRIES: then an error, as the kernel's
        q = np.array([math.pi - TWO_PI * rng.random(), math.pi - TWO_PI * rng.random()])
        p = forward_kinematics(cfg.arm, q)
        # in front of stage 1 in the (tilted) wall's frame
        if cfg.episodes.start_x_min <= p[0] and to_wall_frame(cfg.wall, tilt, p)[0] < cfg.wall.x1:
            return q
    from forcerl_cli.errors import SimulationError

    raise SimulationError("no random start found in 1,000,000 draws: the start region "
                          "[episodes.start_x_min, wall.x1) is empty or too small to sample, "
                          "or the parameters are not finite")
