"""Sim-to-real perturbations: one draw of the factors and the effective experiment it gives.

The ``perturbation`` section of an experiment gives each factor as a value or a range
[min, max] (docs/perturbations.md).  ``sample`` draws one concrete set of factors
(a ``Draw``) from a generator: one uniform per ranged factor, in the fixed order of the
section's fields (two for the per-joint friction scales), nothing for fixed factors, so a
config without ranges draws nothing and training is bit-identical to an unperturbed run.

``effective_config`` folds a draw into the plain sections (arm friction and payload, wall
position, opening, stiffness and damping, force magnitude); the terms the plain model does
not have (wall tilt, wall friction, force-direction error, command delay, sensor noise and
quantisation) stay in the effective config's ``perturbation`` section as fixed values, and
``kernels.pack`` and the reference simulation read them from there.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from forcerl_cli.config import ExperimentConfig, Factor, PerturbationParams

# Factors that stay terms of their own in the effective config (not folded).
OWN_TERMS = ("angle_noise", "velocity_noise", "angle_quantum", "velocity_quantum",
             "force_noise", "force_quantum", "force_angle_error", "delay", "wall_tilt",
             "wall_friction")
PER_JOINT = ("viscous_scale", "coulomb_scale")


@dataclass(frozen=True, slots=True)
class Draw:
    """Concrete factor values; per-joint factors are (joint 1, joint 2)."""

    values: dict[str, float | tuple[float, float]]

    def __getitem__(self, name: str) -> float | tuple[float, float]:
        return self.values[name]


def _names() -> list[str]:
    return [f.name for f in dataclasses.fields(PerturbationParams)
            if f.type in ("Factor", Factor)]


def _nominal(name: str) -> float:
    default = PerturbationParams.__dataclass_fields__[name].default
    return float(default[0])


def delay_substeps(delay_ms: float, dt: float) -> int:
    """Whole substeps of a command delay (validated to be a multiple of dt)."""
    return round(delay_ms / 1000.0 / dt)


def sample(cfg: ExperimentConfig, rng: np.random.Generator) -> Draw:
    """One draw: uniform in each ranged factor, the value of each fixed one.

    A ranged delay is drawn as a whole number of substeps, uniform over its range.
    """
    pt, dt = cfg.perturbation, cfg.simulation.dt
    out: dict[str, float | tuple[float, float]] = {}
    for name in _names():
        f: Factor = getattr(pt, name)
        if not f.ranged:
            out[name] = (f.lo, f.lo) if name in PER_JOINT else f.lo
        elif name == "delay":
            n_lo, n_hi = delay_substeps(f.lo, dt), delay_substeps(f.hi, dt)
            n = min(n_hi, n_lo + int(rng.random() * (n_hi - n_lo + 1)))
            out[name] = n * (dt * 1000.0)
        elif name in PER_JOINT:
            a = f.lo + (f.hi - f.lo) * rng.random()
            b = f.lo + (f.hi - f.lo) * rng.random()
            out[name] = (a, b)
        else:
            out[name] = f.lo + (f.hi - f.lo) * rng.random()
    return Draw(out)


def fixed(cfg: ExperimentConfig) -> Draw:
    """The draw without randomisation: fixed values as given, ranges at their nominal value."""
    out: dict[str, float | tuple[float, float]] = {}
    for name in _names():
        f: Factor = getattr(cfg.perturbation, name)
        v = _nominal(name) if f.ranged else f.lo
        out[name] = (v, v) if name in PER_JOINT else v
    return Draw(out)


def at_levels(cfg: ExperimentConfig, levels: dict[str, float]) -> ExperimentConfig:
    """``cfg`` with the named factors fixed at the given values (all other factors as given)."""
    pt = dataclasses.replace(cfg.perturbation,
                             **{k: Factor((float(v), float(v))) for k, v in levels.items()})
    return dataclasses.replace(cfg, perturbation=pt)


def effective_config(cfg: ExperimentConfig, draw: Draw | None = None) -> ExperimentConfig:
    """The experiment the simulation runs under ``draw`` (default ``fixed(cfg)``)."""
    d = fixed(cfg) if draw is None else draw
    a, w, c, pt = cfg.arm, cfg.wall, cfg.control, cfg.perturbation
    vs, cs = d["viscous_scale"], d["coulomb_scale"]
    arm = dataclasses.replace(a, B1=a.B1 * vs[0], B2=a.B2 * vs[1], Fc1=a.Fc1 * cs[0],
                              Fc2=a.Fc2 * cs[1], m2=a.m2 * d["payload_mass_scale"],
                              I2=a.I2 * d["payload_inertia_scale"])
    ks = d["wall_stiffness_scale"]
    b = w.damping * d["wall_damping_scale"]
    if pt.wall_keep_damping_ratio:
        b *= math.sqrt(ks)
    wall = dataclasses.replace(w, x1=w.x1 + d["wall_x_offset"], x2=w.x2 + d["wall_x_offset"],
                               gap_half=w.gap_half * d["wall_opening_scale"],
                               stiffness=w.stiffness * ks, damping=b)
    control = dataclasses.replace(c, force=c.force * (1.0 + d["force_error"]))
    own = {k: Factor((float(d[k]), float(d[k]))) for k in OWN_TERMS}
    return dataclasses.replace(cfg, arm=arm, wall=wall, control=control,
                               perturbation=PerturbationParams(**own))


def tilt_rad(cfg: ExperimentConfig) -> float:
    """Wall tilt of an effective config [rad]."""
    return math.radians(cfg.perturbation.wall_tilt.lo)


def measure(v: float, std: float, quantum: float, rng: np.random.Generator) -> float:
    """A sensor reading of ``v``: plus N(0, std^2) noise (drawn only if std > 0), then rounded
    to a multiple of ``quantum`` (if > 0).  mirrors: kernels._measure."""
    if std > 0.0:
        v = v + std * rng.standard_normal()
    if quantum > 0.0:
        v = quantum * math.floor(v / quantum + 0.5)
    return v


def measured_joints(cfg: ExperimentConfig, q: np.ndarray, dq: np.ndarray,
                    rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """What the state bins see: noisy, quantised copies of q and dq (q1, q2, dq1, dq2 order).

    The true state is never touched.
    """
    pt = cfg.perturbation
    qn, dqn = pt.angle_noise.lo, pt.velocity_noise.lo
    qq, dqq = pt.angle_quantum.lo, pt.velocity_quantum.lo
    if qn == 0.0 and dqn == 0.0 and qq == 0.0 and dqq == 0.0:
        return q, dq
    mq = np.array([measure(float(q[0]), qn, qq, rng), measure(float(q[1]), qn, qq, rng)])
    mdq = np.array([measure(float(dq[0]), dqn, dqq, rng), measure(float(dq[1]), dqn, dqq, rng)])
    return mq, mdq
