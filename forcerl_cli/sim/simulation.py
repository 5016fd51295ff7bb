"""Reference simulation: one 1 ms substep and one learning step, in plain numpy.

This is the readable form of ``docs/model.md``, section "The simulation", that
``kernels.learning_step`` and ``kernels.train_episodes`` are tested against.  Order within
a substep (semi-implicit Euler by default):

1. p = fk(q), v = J dq;  update the in-recess latch from p;
2. count the substep as pressing stage 2 (success counter) or reset the counter;
3. F_ext = wall_force(p, v, latch);  tau = J^T (F_ctrl - F_ext);
4. ddq = forward_dynamics(q, dq, tau);  integrate (latch held over an RK4 substep).

Velocities, the latch and the success counter carry over between learning steps.

``cfg`` is an effective config (``perturbation.effective_config``; an unperturbed config is
its own): the latch and the success counter use the tool position in the (tilted) wall's
frame, and a command delay of n substeps applies the previous command (``ArmState.command``)
for the first n substeps of a learning step.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from forcerl_cli.config import ExperimentConfig
from forcerl_cli.sim.actions import action_force
from forcerl_cli.sim.contact import pressing_stage2, to_wall_frame, update_latch, wall_force
from forcerl_cli.sim.integrators import INTEGRATORS
from forcerl_cli.sim.model import forward_dynamics, forward_kinematics, jacobian
from forcerl_cli.sim.perturbation import delay_substeps, effective_config, tilt_rad


@dataclass
class ArmState:
    """Simulation state carried from substep to substep."""

    q: np.ndarray  # joint angles [rad], shape (2,)
    dq: np.ndarray  # joint velocities [rad/s], shape (2,)
    in_recess: bool = False  # the wall latch
    hold: int = 0  # consecutive substeps pressing stage 2
    command: np.ndarray = field(default_factory=lambda: np.zeros(2))
    """the last commanded force [N]; a delayed command line still applies it"""

    def copy(self) -> ArmState:
        return ArmState(self.q.copy(), self.dq.copy(), self.in_recess, self.hold,
                        self.command.copy())


def accel(cfg: ExperimentConfig, q: np.ndarray, dq: np.ndarray, F_ctrl: np.ndarray,
          in_recess: bool) -> np.ndarray:
    """ddq of the arm driven by tau = J^T F_ctrl and pushed back by the wall."""
    J = jacobian(cfg.arm, q)
    F_ext = wall_force(cfg.wall, forward_kinematics(cfg.arm, q), J @ dq, in_recess,
                       tilt_rad(cfg), cfg.perturbation.wall_friction.lo)
    return forward_dynamics(cfg.arm, q, dq, J.T @ (F_ctrl - F_ext))


def reference_substep(cfg: ExperimentConfig, state: ArmState, F_ctrl: np.ndarray) -> np.ndarray:
    """Advance ``state`` in place by one substep; return F_ext at its start [N]."""
    p = forward_kinematics(cfg.arm, state.q)
    tilt = tilt_rad(cfg)
    pw = to_wall_frame(cfg.wall, tilt, p)
    state.in_recess = update_latch(cfg.wall, pw, state.in_recess)
    state.hold = state.hold + 1 if pressing_stage2(cfg.wall, pw, state.in_recess) else 0
    F_ext = wall_force(cfg.wall, p, jacobian(cfg.arm, state.q) @ state.dq, state.in_recess,
                       tilt, cfg.perturbation.wall_friction.lo)
    latch = state.in_recess

    def f(q, dq, u):
        return accel(cfg, q, dq, u, latch)

    step = INTEGRATORS[cfg.simulation.integrator]
    state.q, state.dq = step(f, state.q, state.dq, F_ctrl, cfg.simulation.dt)
    return F_ext


def reference_step(cfg: ExperimentConfig, state: ArmState, action: int) -> tuple[float, bool]:
    """One learning step: hold ``action`` for ``step_duration``.

    Returns (reward, success): the largest tool x after any substep [m], and whether the
    success counter passed ``success_hold`` during the step.
    """
    F_ctrl = action_force(cfg.control.force, action, cfg.control.n_actions,
                          cfg.perturbation.force_angle_error.lo)
    n_delay = delay_substeps(cfg.perturbation.delay.lo, cfg.simulation.dt)
    previous, state.command = state.command, F_ctrl
    reward, success = -np.inf, False
    for k in range(cfg.simulation.substeps_per_step):
        reference_substep(cfg, state, previous if k < n_delay else F_ctrl)
        success = success or state.hold > cfg.simulation.hold_substeps
        reward = max(reward, forward_kinematics(cfg.arm, state.q)[0])
    return float(reward), success


def inside_wall(cfg: ExperimentConfig, q1: float, q2: float) -> str | None:
    """Why a start pose is refused (the tool inside the wall), or None if it is allowed.

    The rule for every given start (env reset, evaluation ``--start``, the robustness
    conditions), on the wall ``cfg`` simulates (``perturbation.effective_config``: moved,
    tilted): in the wall's frame (u, w), beyond the floor x2, or beyond the face x1 outside
    the opening |w| < gap_half.  The random starts (``kernels.sample_start``) lie in front
    of x1 in that frame.
    """
    cfg = effective_config(cfg)
    x, y = forward_kinematics(cfg.arm, np.array([q1, q2]))
    w, tilt = cfg.wall, tilt_rad(cfg)
    u, v = to_wall_frame(w, tilt, np.array([x, y]))
    if u > w.x2 or (u > w.x1 and abs(v) >= w.gap_half):
        deg = cfg.perturbation.wall_tilt.lo
        turned = f", tilted {deg:g} deg about ({w.x1:g}, 0)" if tilt else ""
        return (f"start q = ({q1:g}, {q2:g}) rad puts the tool at ({x:.3f}, {y:.3f}) m, inside "
                f"the wall (stage 1 at x = {w.x1:g} m outside |y| < {w.gap_half:g} m, stage 2 "
                f"at x = {w.x2:g} m{turned}); choose angles with the tool in front of it, "
                "e.g. (1, 1)")
    return None
