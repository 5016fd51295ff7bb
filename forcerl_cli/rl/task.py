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
env reward             ``learning.reward``: the learning reward (furthest_x), or
                       -c + success_bonus [success] + gamma Phi(s') - Phi(s)
                       (progress; sparse: Phi = 0), c = REWARD_STEP_COST [m]
Phi(s)                 minus the tool's distance to the recess floor's centre
                       (x2, 0) in the wall's frame [m]; 0 after a terminal step
success                pressing stage 2 for more than ``success_hold``
=====================  ======================================================
"""

from __future__ import annotations

import math

import numpy as np

from forcerl_cli.config import ExperimentConfig
from forcerl_cli.config.sections import REWARD_STEP_COST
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


def potential(cfg: ExperimentConfig, x: float, y: float) -> float:
    """Phi of the progress reward at tool (x, y): minus the distance [m] to the centre of the
    recess floor, (x2, 0) in the frame of the (tilted) wall; 0 for the other rewards."""
    if cfg.learning.reward != "progress":
        return 0.0
    u, w = to_wall_frame(cfg.wall, math.radians(cfg.perturbation.wall_tilt.lo),
                         np.array([x, y]))
    return -math.sqrt((u - cfg.wall.x2) ** 2 + w * w)


def step_reward(cfg: ExperimentConfig, before: tuple[float, float],
                after: tuple[float, float], furthest_x: float, success: bool,
                blown_up: bool) -> float:
    """The env's reward of one step (``learning.reward``), the tool at ``before`` and
    ``after`` (x, y) [m], its largest x ``furthest_x`` [m].

    furthest_x (thesis): ``furthest_x``, plus ``success_bonus`` at success; 0 on a blow-up.
    sparse and progress: -c per step, plus ``success_bonus`` at success; progress adds
    gamma Phi(after) - Phi(before) (Ng et al. 1999: the optimal policies stay those of
    sparse), with Phi = 0 after a terminal step (success ending the episode, a blow-up).
    A blow-up pays -c / (1 - gamma) - Phi(before): as much as never succeeding.  So, with
    success ending the episode, every success is worth more than never succeeding, for
    every gamma in [0, 1); the thesis's reward pays never succeeding about
    0.6 / (1 - gamma) m, more than success for gamma near 1.
    """
    lr = cfg.learning
    if lr.reward == "furthest_x":
        if blown_up:
            return 0.0
        return furthest_x + lr.success_bonus if success else furthest_x
    phi0 = potential(cfg, *before)
    if blown_up:
        return -REWARD_STEP_COST / (1.0 - lr.gamma) - phi0
    r = -REWARD_STEP_COST + lr.success_bonus if success else -REWARD_STEP_COST
    if success and lr.terminal != "continue":
        return r - phi0
    return r + lr.gamma * potential(cfg, *after) - phi0
