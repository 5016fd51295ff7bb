"""Force hand-over at success: a PI regulator on the measured normal contact force takes over
from the policy and holds ``F_ref`` against the recess floor (``docs/model.md``, section
"Force hand-over").

``hand_over`` continues a rollout from the state it stopped in, at the substep after
success, with the compiled regulator (``sim.compiled.CompiledArm.regulate``, which runs
``kernels.regulate``); ``reference_regulate`` is its readable
twin; ``handover_metrics`` measures how the force settled.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from forcerl_cli.config import ExperimentConfig
from forcerl_cli.sim import layouts as lay
from forcerl_cli.sim.compiled import CompiledArm
from forcerl_cli.sim.model import jacobian
from forcerl_cli.sim.simulation import ArmState, reference_substep

STEADY_STATE_WINDOW = 0.5  # the steady-state error is the mean error over the last 0.5 s [s]


@dataclass(frozen=True, slots=True, kw_only=True)
class HandoverMetrics:
    """How the force regulator settled after the hand-over at success."""

    force_ref_n: float
    """the regulated contact force F_ref [N]"""
    start_s: float
    """time of the hand-over (the first regulated substep) [s]"""
    initial_force_n: float
    """normal contact force measured at the hand-over [N]"""
    settling_s: float | None
    """time after the hand-over until |F - F_ref| stays within the band; None if never [s]"""
    overshoot_n: float
    """largest excursion past F_ref in the direction of the step [N] (0 if none)"""
    overshoot_pct: float
    """``overshoot_n`` in per cent of F_ref [%]"""
    steady_state_error_n: float
    """mean F - F_ref over the last 0.5 s of the horizon [N]"""


def regulator_gains(cfg: ExperimentConfig) -> np.ndarray:
    """The gains of the compiled regulator, one ``layouts.GAINS`` row."""
    e = cfg.evaluation
    gains = np.zeros(lay.GAINS.n)
    gains[lay.G_KP], gains[lay.G_KI], gains[lay.G_DAMPING] = e.hold_kp, e.hold_ki, e.hold_damping
    gains[lay.G_TANGENTIAL_DAMPING] = e.hold_tangential_damping
    gains[lay.G_FORCE_LIMIT] = e.hold_force_limit
    return gains


def hand_over(cfg: ExperimentConfig, arm: CompiledArm, st: np.ndarray, k0: int,
              n_substeps: int, f_ref: float, f0: float) -> tuple[int, lay.Rows]:
    """Regulate the contact force to ``f_ref`` [N] for ``n_substeps`` from state ``st`` (in
    place), the first regulated substep being substep ``k0`` of the run and ``f0`` [N] the
    normal force measured by the substep before it.

    Returns (status, the regulated substeps as ``layouts.RECORD`` rows).
    """
    out = arm.regulate(st, n_substeps, first_substep=k0, f_ref=f_ref,
                       gains=regulator_gains(cfg), f_measured=f0)
    return out.status, out.record


def reference_regulate(cfg: ExperimentConfig, state: ArmState, n_substeps: int, f_ref: float,
                       f_meas: float) -> np.ndarray:
    """Readable twin of ``kernels.regulate``: returns rows (Fx, Fy, ux, uy) per substep.

    PI on the contact force measured one substep earlier, along the wall normal (+x):
    u_x = F_ref + Kp e + Ki int(e dt) - Dn v_x, clamped to [0, hold_force_limit] with the
    integral frozen while clamped; u_y = -Dt v_y damps the motion along the wall.
    """
    e_ = cfg.evaluation
    integral, rows = 0.0, []
    for _ in range(n_substeps):
        vx, vy = jacobian(cfg.arm, state.q) @ state.dq
        e = f_ref - f_meas
        ux = f_ref + e_.hold_kp * e + e_.hold_ki * (integral + e * cfg.simulation.dt)
        ux -= e_.hold_damping * vx
        if ux > e_.hold_force_limit:
            ux = e_.hold_force_limit
        elif ux < 0.0:
            ux = 0.0
        else:
            integral += e * cfg.simulation.dt
        uy = -e_.hold_tangential_damping * vy
        fx, fy = reference_substep(cfg, state, np.array([ux, uy]))
        f_meas = float(fx)
        rows.append((fx, fy, ux, uy))
    return np.array(rows).reshape(-1, 4)


def handover_metrics(cfg: ExperimentConfig, record: lay.Rows | np.ndarray, f_ref: float,
                     f0: float) -> HandoverMetrics | None:
    """Settling time, overshoot and steady-state error of the regulated part of a record
    (``layouts.RECORD`` rows)."""
    if len(record) == 0:
        return None
    rows = lay.RECORD.rows(np.asarray(record))
    f, t = rows["fx"], rows["t"]
    t0 = float(t[0])
    band = cfg.evaluation.settle_band * f_ref
    outside = np.flatnonzero(np.abs(f - f_ref) > band)
    if len(outside) == 0:
        settling: float | None = 0.0
    elif outside[-1] == len(f) - 1:
        settling = None
    else:
        settling = float(t[outside[-1] + 1] - t0)
    direction = 1.0 if f_ref >= f0 else -1.0
    overshoot = max(0.0, float(np.max(direction * (f - f_ref))))
    m = max(1, min(len(f), round(STEADY_STATE_WINDOW / cfg.simulation.dt)))
    return HandoverMetrics(
        force_ref_n=f_ref, start_s=t0, initial_force_n=f0, settling_s=settling,
        overshoot_n=overshoot, overshoot_pct=100.0 * overshoot / f_ref,
        steady_state_error_n=float(np.mean(f[-m:] - f_ref)))
