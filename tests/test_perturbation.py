"""Perturbations: each new physics term, domain randomisation, and their bad input."""

import math

import numpy as np
import pytest

from forcerl_cli import load_experiment
from forcerl_cli.config import ConfigError
from forcerl_cli.rl.learning import AgentState, train
from forcerl_cli.sim import kernels
from forcerl_cli.sim import layouts as lay
from forcerl_cli.sim.actions import action_force
from forcerl_cli.sim.contact import rotate, to_wall_frame, wall_force
from forcerl_cli.sim.model import inverse_kinematics, jacobian, mass_matrix
from forcerl_cli.sim.perturbation import effective_config, sample


def rot(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s], [s, c]])


@pytest.mark.parametrize("mu", [0.0, 0.3])
def test_tilted_wall_is_the_untilted_wall_in_a_rotated_frame(mu):
    cfg = load_experiment({}, ["wall.side_walls=true"])
    w = cfg.wall
    pivot = np.array([w.x1, 0.0])
    rng = np.random.default_rng(1)
    for _ in range(2000):
        tilt = math.radians(rng.uniform(-30, 30))
        p = np.array([rng.uniform(0.5, 0.7), rng.uniform(-0.2, 0.2)])
        v = rng.uniform(-1, 1, 2)
        latch = bool(rng.random() < 0.5)
        # the same point and velocity seen from a frame turned with the wall
        p_w = pivot + rot(-tilt) @ (p - pivot)
        np.testing.assert_allclose(to_wall_frame(w, tilt, p), p_w, atol=1e-15)
        expect = rot(tilt) @ wall_force(w, p_w, rot(-tilt) @ v, latch, 0.0, mu)
        np.testing.assert_allclose(wall_force(w, p, v, latch, tilt, mu), expect, atol=1e-9)
        np.testing.assert_allclose(rotate(tilt, rotate(-tilt, v)), v, atol=1e-15)


def test_tilted_wall_kernel_latch_and_success_follow_the_rotated_recess():
    # a tool pressed into the middle of the tilted recess floor counts as success
    tilt = 10.0
    cfg = load_experiment({}, ["wall.side_walls=true", f"perturbation.wall_tilt={tilt}"])
    w = cfg.wall
    a = math.radians(tilt)
    floor = np.array([w.x1, 0.0]) + rot(a) @ np.array([w.x2 - w.x1 + 0.001, 0.09])
    q = inverse_kinematics(cfg.arm, floor)
    p = kernels.pack(cfg)
    st = np.array([q[0], q[1], 0.0, 0.0, 1.0, 0.0, 0.0, 0.0])
    *_, fx, fy = kernels.substep(p, st, 0.0, 0.0, kernels.integrator_arg(p))
    assert st[4] == 1.0 and st[5] == 1.0  # in the recess, pressing its floor
    # the floor pushes back along the tilted normal
    assert math.isclose(math.atan2(fy, fx), a, abs_tol=1e-12) and fx > 0
    # the same point is inside the untilted stage 1 only by tilt: untilted, it is past x2 too
    st0 = np.array([q[0], q[1], 0.0, 0.0, 1.0, 0.0])
    kernels.substep(kernels.pack(load_experiment({}, ["wall.side_walls=true"])), st0, 0.0, 0.0,
                    None)
    assert floor[0] < w.x2 and st0[5] == 0.0


def energy(cfg, q, dq):
    """Kinetic energy of the arm plus stage 1's spring potential (no damper, no gravity)."""
    from forcerl_cli.sim.model import forward_kinematics
    ke = 0.5 * dq @ mass_matrix(cfg.arm, q) @ dq
    tilt = math.radians(cfg.perturbation.wall_tilt.lo)
    u = to_wall_frame(cfg.wall, tilt, forward_kinematics(cfg.arm, q))[0]
    d = max(0.0, u - cfg.wall.x1)
    return ke + 0.5 * cfg.wall.stiffness * d * d


def slide_along_wall(mu, tilt=0.0):
    """The arm thrown at stage 1 obliquely, no control, no joint friction, no wall damper."""
    cfg = load_experiment({}, ["arm.B1=0", "arm.B2=0", "wall.damping=0", "wall.gap_half=0.01",
                               f"perturbation.wall_friction={mu}",
                               f"perturbation.wall_tilt={tilt}"])
    a = math.radians(tilt)
    # just in front of stage 1, moving into it (0.1 m/s) and along it (-0.4 m/s), wall frame
    q = inverse_kinematics(cfg.arm, np.array([cfg.wall.x1, 0.0]) + rot(a) @ [-0.002, 0.25])
    dq = np.linalg.solve(jacobian(cfg.arm, q), rot(a) @ [0.1, -0.4])
    p = kernels.pack(cfg)
    st = np.array([q[0], q[1], dq[0], dq[1], 0.0, 0.0])
    out = []
    for _ in range(600):
        x, y, vx, vy, fx, fy = kernels.substep(p, st, 0.0, 0.0, kernels.integrator_arg(p))
        out.append((energy(cfg, st[:2], st[2:4]), fx, fy, vx, vy))
    return np.array(out)


@pytest.mark.parametrize("tilt", [0.0, 8.0])
def test_wall_friction_never_adds_energy(tilt):
    free = slide_along_wall(0.0, tilt)
    rough = slide_along_wall(0.3, tilt)
    assert np.abs(rough[:, 2]).max() > 1.0 or np.abs(rough[:, 1]).max() > 1.0  # it touched
    # friction's power on the arm, -F_t . v, is never positive (F_ext minus its normal part)
    cfg = load_experiment({}, ["wall.damping=0"])
    a = math.radians(tilt)
    t_hat = np.array([-math.sin(a), math.cos(a)])
    n_hat = np.array([math.cos(a), math.sin(a)])
    for _, fx, fy, vx, vy in rough:
        f = np.array([fx, fy])
        ft = f - (f @ n_hat) * n_hat
        assert -(ft @ np.array([vx, vy])) <= 1e-12
        assert abs(f @ t_hat) <= 0.3 * max(0.0, f @ n_hat) + 1e-9  # |F_t| <= mu F_n
    # the energy under friction ends below the frictionless run and never exceeds the start
    assert rough[-1, 0] < free[-1, 0]
    assert rough[:, 0].max() <= rough[0, 0] * (1 + 1e-3)
    assert cfg  # (config of the comparison is valid)


@pytest.mark.slow
def test_delay_line_is_exact():
    delay = 20
    cfg = load_experiment({}, ["simulation.step_duration=0.05", f"perturbation.delay={delay}"])
    p = kernels.pack(cfg)
    nsub = cfg.simulation.substeps_per_step
    actions = np.array([18, 27, 9, 0, 30, 18], np.int64)
    n = nsub * len(actions)
    rec = np.zeros((n, lay.N_REC))
    st = np.array([1.0, 1.0, 0, 0, 0, 0, 0, 0])
    kernels.rollout(p, st, n, lay.POLICY_SEQUENCE, np.zeros(1, np.int64), 0, actions, False,
                    np.random.default_rng(0), rec, True)
    commanded = np.array([action_force(10.0, int(actions[k // nsub]), 37) for k in range(n)])
    applied = rec[:, [lay.R_FCX, lay.R_FCY]]
    np.testing.assert_array_equal(applied[:delay], 0.0)  # nothing commanded before t = 0
    np.testing.assert_array_equal(applied[delay:], commanded[:-delay])
    # the learning step holds the previous command for exactly `delay` substeps
    st = np.array([1.0, 1.0, 0, 0, 0, 0, 3.0, -4.0])
    ref = st.copy()
    kernels.learning_step(p, st, 27, kernels.integrator_arg(p))
    F = action_force(10.0, 27, 37)
    for k in range(nsub):
        kernels.substep(p, ref, *((3.0, -4.0) if k < delay else F), kernels.integrator_arg(p))
    np.testing.assert_array_equal(st[:6], ref[:6])
    np.testing.assert_array_equal(st[6:], F)


def test_sensor_noise_never_touches_the_true_state():
    noisy = load_experiment({}, ["perturbation.angle_noise=0.05", "perturbation.velocity_noise=1",
                                 "perturbation.angle_quantum=0.01"])
    clean = load_experiment({})
    rec = {}
    for name, cfg in (("noisy", noisy), ("clean", clean)):
        st = np.array([1.0, 1.0, 0, 0, 0, 0, 0, 0])
        r = np.zeros((3000, lay.N_REC))
        kernels.rollout(kernels.pack(cfg), st, 3000, lay.POLICY_CONSTANT,
                        np.zeros(625, np.int64), 18, np.zeros(1, np.int64), False,
                        np.random.default_rng(0), r, True)
        rec[name] = r
    np.testing.assert_array_equal(rec["noisy"], rec["clean"])  # a blind policy: same path
    # the measured index sees noise, the state array stays bit for bit
    p = kernels.pack(noisy)
    st = np.array([0.3, 1.2, 0.4, -0.2, 0.0, 0.0])
    before = st.copy()
    seen = {kernels.measured_state_index(p, st, np.random.default_rng(i), np.zeros(4))
            for i in range(200)}
    np.testing.assert_array_equal(st, before)
    assert kernels.state_index(p, st) in seen and len(seen) > 1


def test_nominal_perturbation_section_is_bit_identical_to_none():
    base = ["learning.state=tool_position", "simulation.step_duration=0.5", "episodes.steps=6",
            "wall.side_walls=true", "learning.terminal=absorb"]
    nominal = ["perturbation.viscous_scale=1", "perturbation.wall_tilt=0",
               "perturbation.delay=0", "perturbation.angle_noise=0",
               "perturbation.wall_stiffness_scale=1"]
    a, b = (AgentState.new(load_experiment({}, base)),
            AgentState.new(load_experiment({}, base + nominal)))
    for cfg, agent in ((load_experiment({}, base), a), (load_experiment({}, base + nominal), b)):
        list(train(cfg, agent, 60))
    np.testing.assert_array_equal(a.Q, b.Q)
    assert a.rng.bit_generator.state == b.rng.bit_generator.state
    np.testing.assert_array_equal(kernels.pack(load_experiment({})),
                                  kernels.pack(load_experiment({}, nominal)))


def test_domain_randomisation_resumes_bit_for_bit():
    cfg = load_experiment({"seed": 3}, [
        "learning.state=tool_position", "simulation.step_duration=0.5", "episodes.steps=6",
        "wall.side_walls=true", "learning.terminal=absorb", "perturbation.wall_tilt=[-10,10]",
        "perturbation.delay=[0,20]", "perturbation.angle_noise=[0,0.01]",
        "perturbation.wall_friction=[0,0.3]"])
    one, two = AgentState.new(cfg), AgentState.new(cfg)
    list(train(cfg, one, 80))
    list(train(cfg, two, 30))
    list(train(cfg, two, 50))
    np.testing.assert_array_equal(one.Q, two.Q)
    assert one.rng.bit_generator.state == two.rng.bit_generator.state
    # every ranged factor is drawn within its range
    rng = np.random.default_rng(0)
    for _ in range(200):
        d = sample(cfg, rng)
        assert -10 <= d["wall_tilt"] <= 10 and 0 <= d["wall_friction"] <= 0.3
        assert d["delay"] in {float(k) for k in range(21)}
        e = effective_config(cfg, d)
        assert e.perturbation.wall_tilt.lo == d["wall_tilt"]


def test_damping_ratio_kept_under_stiffness_scale():
    cfg = load_experiment({}, ["perturbation.wall_stiffness_scale=4",
                               "perturbation.wall_keep_damping_ratio=true"])
    e = effective_config(cfg)
    assert e.wall.stiffness == 4e4 and e.wall.damping == pytest.approx(60.0)
    # b / sqrt(k) (the damping ratio at any effective mass) is unchanged
    assert e.wall.damping / math.sqrt(e.wall.stiffness) == pytest.approx(30 / math.sqrt(1e4))


@pytest.mark.parametrize("override, message", [
    ("perturbation.wall_tilt=[10,-10]", "needs min <= max"),
    ("perturbation.angle_noise=-0.01", "must be >= 0"),
    ("perturbation.force_noise=[-1,1]", "must be >= 0"),
    ("perturbation.wall_tilt=40", "cuts into the start region"),
    ("perturbation.delay=2.5", "not a multiple of simulation.dt"),
    ("perturbation.delay=[0,0.5]", "not a multiple of simulation.dt"),
    ("perturbation.wall_tilt=[a,1]", "a number or a range"),
    ("perturbation.wall_tlit=3", "did you mean 'wall_tilt'"),
])
def test_bad_perturbation_is_one_clear_line(override, message):
    with pytest.raises(ConfigError) as exc:
        load_experiment({}, [override])
    assert len(exc.value.problems) == 1 and message in exc.value.problems[0]


@pytest.mark.slow
def test_force_noise_reaches_the_regulator_only_as_a_measurement():
    from forcerl_cli.evaluation.protocol import regulator_gains

    def run(cfg, rng):
        q = inverse_kinematics(cfg.arm, np.array([cfg.wall.x2 + 0.001, 0.0]))
        st = np.array([q[0], q[1], 0.0, 0.0, 1.0, 0.0])
        rec = np.zeros((500, lay.N_REC))
        args = (kernels.pack(cfg), st, 500, 0, 5.0, regulator_gains(cfg), 10.0, rec, True)
        kernels.regulate(*args) if rng is None else kernels.regulate(*args, rng)
        return rec

    clean = load_experiment({}, ["wall.side_walls=true"])
    noisy = load_experiment({}, ["wall.side_walls=true", "perturbation.force_noise=1"])
    # without noise the measured force is the true one, with or without a generator
    np.testing.assert_array_equal(run(clean, None), run(clean, np.random.default_rng(1)))
    np.testing.assert_array_equal(run(noisy, None), run(clean, None))
    r = run(noisy, np.random.default_rng(1))
    assert not np.array_equal(r, run(clean, None))  # the regulator reacts to the noise
    assert abs(np.mean(r[-200:, lay.R_FX]) - 5.0) < 0.5  # and still holds 5 N on average
