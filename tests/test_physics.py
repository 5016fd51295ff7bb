"""Physics invariants of the reference model and the wall (``docs/model.md``: "The arm",
"The wall", "The simulation")."""

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from forcerl_cli import load_experiment
from forcerl_cli.sim.contact import wall_force
from forcerl_cli.sim.integrators import rk4_step, semi_implicit_euler_step
from forcerl_cli.sim.model import (
    coriolis_matrix,
    forward_dynamics,
    forward_kinematics,
    inverse_kinematics,
    jacobian,
    kinetic_energy,
    mass_matrix,
)
from forcerl_cli.sim.simulation import ArmState, reference_step

CFG = load_experiment({})
ARM = CFG.arm
angles = st.floats(-math.pi, math.pi)
speeds = st.floats(-5, 5)


def test_mass_matrix_hand_computed_at_q2_zero():
    # D11 = 17.9*0.277^2 + 3.25*(0.4^2 + 0.09^2 + 2*0.4*0.09) + 0.54 + 0.04 + 0.167
    d11 = 17.9 * 0.277**2 + 3.25 * (0.16 + 0.0081 + 0.072) + 0.54 + 0.04 + 0.167
    d12 = 3.25 * (0.0081 + 0.036) + 0.04
    d22 = 3.25 * 0.0081 + 0.04 + 0.019
    np.testing.assert_allclose(mass_matrix(ARM, np.zeros(2)), [[d11, d12], [d12, d22]])


@given(angles, angles)
def test_mass_matrix_symmetric_positive_definite(q1, q2):
    D = mass_matrix(ARM, np.array([q1, q2]))
    assert D[0, 1] == D[1, 0]
    assert np.all(np.linalg.eigvalsh(D) > 0)


@given(angles, angles, speeds, speeds)
def test_ddot_D_minus_2C_is_skew_symmetric(q1, q2, dq1, dq2):
    q, dq, h = np.array([q1, q2]), np.array([dq1, dq2]), 1e-6
    dD = (mass_matrix(ARM, q + h * dq) - mass_matrix(ARM, q - h * dq)) / (2 * h)
    N = dD - 2 * coriolis_matrix(ARM, q, dq)
    np.testing.assert_allclose(N, -N.T, atol=1e-7)


@given(angles, angles)
def test_jacobian_is_derivative_of_forward_kinematics(q1, q2):
    q, h = np.array([q1, q2]), 1e-6
    num = np.column_stack([(forward_kinematics(ARM, q + h * e) - forward_kinematics(ARM, q - h * e))
                           / (2 * h) for e in np.eye(2)])
    np.testing.assert_allclose(jacobian(ARM, q), num, atol=1e-8)


@given(st.floats(0.13, 0.67), st.floats(-math.pi, math.pi))
def test_inverse_kinematics_round_trip(r, phi):
    p = np.array([r * math.cos(phi), r * math.sin(phi)])
    q = inverse_kinematics(ARM, p)
    assert q[1] >= 0  # elbow-down branch
    np.testing.assert_allclose(forward_kinematics(ARM, q), p, atol=1e-10)


def test_inverse_kinematics_out_of_reach_is_an_error():
    import pytest

    from forcerl_cli.errors import ForcerlError
    with pytest.raises(ForcerlError, match="out of reach"):
        inverse_kinematics(ARM, np.array([0.9, 0.0]))


def _free(cfg_overrides):
    """Free motion: the arm's dynamics with tau = u and no wall."""
    cfg = load_experiment({}, cfg_overrides)
    return cfg, lambda q, dq, u: forward_dynamics(cfg.arm, q, dq, u)


def test_energy_conserved_in_free_motion_under_rk4():
    cfg, f = _free(["arm.B1=0", "arm.B2=0"])
    q, dq = np.array([2.0, 1.0]), np.array([1.5, -2.0])
    E0 = kinetic_energy(cfg.arm, q, dq)
    for _ in range(2000):  # 2 s
        q, dq = rk4_step(f, q, dq, np.zeros(2), 1e-3)
    assert abs(kinetic_energy(cfg.arm, q, dq) - E0) < 1e-9 * E0


def test_rk4_error_shrinks_about_16x_when_dt_halves():
    cfg, f = _free(["arm.B1=0", "arm.B2=0"])
    q0, dq0 = np.array([2.0, 1.0]), np.array([1.5, -2.0])

    def run(dt, n):
        q, dq = q0, dq0
        for _ in range(n):
            q, dq = rk4_step(f, q, dq, np.zeros(2), dt)
        return q

    exact = run(1e-3 / 8, 8 * 100)
    e1 = np.abs(run(1e-2, 10) - exact).max()
    e2 = np.abs(run(5e-3, 20) - exact).max()
    assert e1 / e2 > 12


@settings(max_examples=20, deadline=None)
@given(angles, angles, speeds, speeds)
def test_energy_never_increases_with_friction(q1, q2, dq1, dq2):
    cfg, f = _free([])
    q, dq = np.array([q1, q2]), np.array([dq1, dq2])
    E = kinetic_energy(cfg.arm, q, dq)
    for _ in range(200):
        q, dq = rk4_step(f, q, dq, np.zeros(2), 1e-3)
        E_next = kinetic_energy(cfg.arm, q, dq)
        assert E_next <= E + 1e-12
        E = E_next


@given(st.floats(0.3, 0.8), st.floats(-0.3, 0.3), st.floats(-2, 2), st.floats(-2, 2),
       st.booleans(), st.booleans())
def test_wall_never_pulls(x, y, vx, vy, in_recess, side_walls):
    cfg = load_experiment({}, [f"wall.side_walls={str(side_walls).lower()}"])
    F = wall_force(cfg.wall, np.array([x, y]), np.array([vx, vy]), in_recess)
    assert F[0] >= 0  # the tool pushes the wall, never the other way round
    assert F[1] * y >= 0  # side faces only push the tool back towards the recess centre
    if x <= (cfg.wall.x2 if in_recess else cfg.wall.x1):
        assert F[0] == 0


def test_static_penetration_is_F_over_k():
    """Pushing +x with 10 N against stage 1 settles at 1 mm penetration (k = 1e4 N/m)."""
    cfg = load_experiment({})
    q = inverse_kinematics(cfg.arm, np.array([0.55, 0.2]))  # |y| > gap: stage 1 is solid
    state = ArmState(q, np.zeros(2))
    for _ in range(30):  # 3 s of action 18 (+x)
        reference_step(cfg, state, 18)
    p = forward_kinematics(cfg.arm, state.q)
    assert not state.in_recess
    np.testing.assert_allclose(p[0] - cfg.wall.x1, 10.0 / cfg.wall.stiffness, rtol=1e-3)


def test_semi_implicit_euler_order():
    f = lambda q, dq, u: -q  # noqa: E731  harmonic oscillator
    q, dq = semi_implicit_euler_step(f, np.array([1.0]), np.array([0.0]), np.zeros(1), 0.1)
    assert dq[0] == -0.1 and q[0] == 1.0 - 0.01  # q uses the new dq


def test_forward_dynamics_with_zero_torque_at_rest_is_zero():
    np.testing.assert_allclose(forward_dynamics(ARM, np.array([0.3, 1.0]), np.zeros(2),
                                                np.zeros(2)), 0.0)
