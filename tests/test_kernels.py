"""The compiled kernels agree with the readable reference (stumpy's naive.py idea)."""

import math

import numpy as np
import pytest

from forcerl_cli import load_experiment
from forcerl_cli.rl.learning import AgentState, reference_train, train
from forcerl_cli.rl.task import state_index
from forcerl_cli.sim import kernels, sharing
from forcerl_cli.sim import layouts as lay
from forcerl_cli.sim.actions import action_force
from forcerl_cli.sim.model import inverse_kinematics
from forcerl_cli.sim.perturbation import effective_config
from forcerl_cli.sim.simulation import ArmState, reference_step, reference_substep

VARIANTS = {
    "thesis": [],
    "rk4+side": ["simulation.integrator=rk4", "wall.side_walls=true"],
    "friction+gravity": ["arm.Fc1=0.5", "arm.Fc2=0.2", "arm.gravity=0.5"],
    "velocity_bins": ["learning.velocity_bins=5", "learning.velocity_limit=0.8"],
    "tool_position": ["learning.state=tool_position", "learning.tool_bin_width=0.07",
                      "seed=11"],
    # perturbation terms (the reference runs the effective config)
    "tilt+friction": ["wall.side_walls=true", "perturbation.wall_tilt=7",
                      "perturbation.wall_friction=0.3"],
    "tilt+friction rk4": ["simulation.integrator=rk4", "wall.side_walls=true",
                          "perturbation.wall_tilt=-9", "perturbation.wall_friction=0.2"],
    "scaled arm and wall": ["wall.side_walls=true", "arm.Fc1=0.3", "perturbation.viscous_scale=1.7",
                            "perturbation.coulomb_scale=0.6",
                            "perturbation.payload_mass_scale=1.3",
                            "perturbation.payload_inertia_scale=0.8",
                            "perturbation.wall_x_offset=-0.03",
                            "perturbation.wall_stiffness_scale=3",
                            "perturbation.wall_keep_damping_ratio=true",
                            "perturbation.wall_opening_scale=0.8"],
}


def random_states(cfg, rng, n):
    """Tool tips near and inside both wall stages, random velocities and latches."""
    out = []
    while len(out) < n:
        p = np.array([rng.uniform(0.45, 0.67), rng.uniform(-0.25, 0.25)])
        try:
            q = inverse_kinematics(cfg.arm, p)
        except Exception:
            continue
        out.append(ArmState(q, rng.uniform(-3, 3, 2), bool(rng.random() < 0.5),
                            int(rng.integers(0, 3))))
    return out


def as_array(s, n=6):
    out = np.array([*s.q, *s.dq, float(s.in_recess), float(s.hold), *s.command])
    return out[:n]


@pytest.mark.parametrize("variant", VARIANTS)
@pytest.mark.slow
def test_substep_matches_reference_on_1000_states(variant):
    cfg = load_experiment({}, VARIANTS[variant])
    p = kernels.pack(cfg)
    rng = np.random.default_rng(7)
    for s in random_states(cfg, rng, 1000):
        F = action_force(10.0, int(rng.integers(0, 37)), 37)
        st = as_array(s)
        kernels.substep(p, st, F[0], F[1], kernels.integrator_arg(p))
        reference_substep(effective_config(cfg), s, F)
        np.testing.assert_allclose(st, as_array(s), rtol=1e-10, atol=1e-13)
        assert kernels.state_index(p, st) == state_index(cfg, s.q, s.dq)


@pytest.mark.parametrize("extra", [[], ["perturbation.delay=20", "perturbation.wall_tilt=5",
                                         "perturbation.force_angle_error=-4",
                                         "perturbation.force_error=0.1"],
                                   ["simulation.integrator=rk4"]])
def test_learning_step_matches_reference(extra):
    cfg = load_experiment({}, ["wall.side_walls=true", *extra])
    p = kernels.pack(cfg)
    rng = np.random.default_rng(3)
    for s in random_states(cfg, rng, 30):
        a = int(rng.integers(0, 37))
        s.command = action_force(10.0, int(rng.integers(0, 37)), 37)  # the previous command
        st = as_array(s, lay.N_STATE)
        r_fast, ok_fast, status = kernels.learning_step(p, st, a, kernels.integrator_arg(p))
        r_ref, ok_ref = reference_step(effective_config(cfg), s, a)
        assert status == lay.OK and ok_fast == ok_ref
        assert math.isclose(r_fast, r_ref, rel_tol=1e-9)
        np.testing.assert_allclose(st, as_array(s, lay.N_STATE), rtol=1e-8, atol=1e-10)


@pytest.mark.parametrize("overrides", [
    ["episodes.steps=10"],
    ["episodes.steps=10", "simulation.integrator=rk4"],  # the RK4 build of the kernel
    ["learning.terminal=absorb", "learning.learning_rate=count", "simulation.step_duration=0.5",
     "episodes.steps=6", "wall.side_walls=true", "learning.epsilon=0.5"],
    ["learning.state=tool_position", "learning.success_bonus=20", "learning.replay_sweeps=5",
     "learning.learning_rate=mean", "learning.epsilon_decay=0.1", "learning.epsilon_min=0.2",
     "learning.terminal=absorb", "simulation.step_duration=0.5", "episodes.steps=6",
     "wall.side_walls=true"],
    # domain randomisation and sensor noise: the same draws, in the same order
    ["learning.state=tool_position", "learning.success_bonus=20", "learning.terminal=absorb",
     "simulation.step_duration=0.5", "episodes.steps=6", "wall.side_walls=true",
     "perturbation.wall_tilt=[-10,10]", "perturbation.angle_noise=[0,0.01]",
     "perturbation.velocity_noise=0.05", "perturbation.angle_quantum=0.002",
     "perturbation.delay=[0,20]", "perturbation.viscous_scale=[0.5,2]",
     "perturbation.wall_friction=[0,0.3]", "perturbation.force_angle_error=[-5,5]",
     "perturbation.wall_x_offset=[-0.05,0.02]", "perturbation.wall_stiffness_scale=[0.5,2]"],
])
@pytest.mark.slow
def test_train_kernel_matches_reference_loop(overrides):
    cfg = load_experiment({"seed": 5}, overrides)
    ref, fast = AgentState.new(cfg), AgentState.new(cfg)
    chunk_ref = reference_train(cfg, ref, 4)
    chunks = list(train(cfg, fast, 4))
    np.testing.assert_allclose(fast.Q, ref.Q, rtol=1e-9, atol=1e-12)
    np.testing.assert_array_equal(fast.guide, ref.guide)
    np.testing.assert_array_equal(fast.visits, ref.visits)
    assert fast.rng.bit_generator.state == ref.rng.bit_generator.state  # same draws
    got = np.concatenate([c.episodes["mean_reward"] for c in chunks])
    np.testing.assert_allclose(got, chunk_ref.episodes["mean_reward"], rtol=1e-9)
    assert fast.substeps == ref.substeps
    np.testing.assert_allclose(fast.transitions, ref.transitions, rtol=1e-9, atol=1e-12)


def test_rollout_always_plus_x_from_thesis_start_succeeds():
    cfg = load_experiment({})
    p = kernels.pack(cfg)
    st = np.array([1.0, 1.0, 0, 0, 0, 0])
    rec = np.zeros((6000, lay.N_REC))
    out = kernels.rollout(p, st, 6000, lay.POLICY_CONSTANT, np.zeros(625, np.int64), 18,
                          np.zeros(1, np.int64), False, np.random.default_rng(0), rec, True,
                          False)
    status, first_contact, recess, success_at = out[:4]
    assert status == lay.OK and 0 < first_contact < recess < success_at < 6000
    # the success counter passed 100 substeps of pressing stage 2 at success_at
    assert rec[success_at, lay.R_HOLD] == cfg.simulation.hold_substeps + 1
    assert rec[success_at, lay.R_X] > cfg.wall.x2


def test_shared_vector_step_equals_serial_bit_for_bit():
    """The vector step shared among threads (a worker claiming chunks beside the calling
    thread, ``sim.sharing``) gives the serial kernel's states, events and flags exactly, with
    copies of different physics, some resetting, and a bad action rejected alike; its worker
    stops when told."""
    variants = [[], ["wall.side_walls=true", "perturbation.wall_tilt=7",
                     "perturbation.wall_friction=0.2"],
                ["perturbation.delay=20", "simulation.integrator=rk4"]]
    n = 12
    P = np.array([kernels.pack(load_experiment({}, variants[i % 3])) for i in range(n)])
    rng = np.random.default_rng(5)
    st0 = np.zeros((n, lay.N_STATE))
    for i in range(n):
        kernels.sample_start(P[i], rng, st0[i])
    runs = []
    for shared in (False, True):
        s, t = st0.copy(), np.zeros(n, np.int64)
        ev, obs = np.zeros((n, lay.N_EV)), np.zeros((n, lay.N_OBS))
        a, resetting = np.zeros(n, np.int64), np.zeros(n, np.bool_)
        r, te, tr = np.empty(n), np.empty(n, np.bool_), np.empty(n, np.bool_)
        act_rng = np.random.default_rng(9)
        workers = None
        out = []
        for k in range(31):
            a[:] = act_rng.integers(0, 37, n)
            resetting[:] = act_rng.random(n) < 0.1
            if k == 30:
                a[3], resetting[3] = 37, False
            args = (P, s, a, resetting, 100, t, 25, 10.0, k % 2 == 0, ev, obs, r, te, tr)
            if not shared:
                bad = kernels.env_vector_step(*args)
            else:
                if workers is None:
                    workers = sharing.Workers(2, n, kernels.env_vector_serve, args)
                bad = kernels.env_vector_step_shared(*args, workers.ctl, workers.next_tag())
            out.append((bad, s.copy(), t.copy(), ev.copy(), obs.copy(), r.copy(), te.copy(),
                        tr.copy()))
        if workers is not None:
            thread = workers._threads[0]
            workers.close()
            assert not thread.is_alive()
        runs.append(out)
    serial, parallel = runs
    assert serial[-1][0] == parallel[-1][0] == 3
    for a_step, b_step in zip(serial, parallel, strict=True):
        assert a_step[0] == b_step[0]
        for x, y in zip(a_step[1:], b_step[1:], strict=True):
            np.testing.assert_array_equal(x, y)


@pytest.mark.slow
def test_training_kernels_refuse_an_integrator_argument_that_disagrees():
    """The compile-time integrator choice must match the packed one (kernels.integrator_arg):
    an RK4 experiment stepped as Euler would be a silent wrong result."""
    p = kernels.pack(load_experiment({}, ["simulation.integrator=rk4"]))
    st = np.zeros(lay.N_STATE)
    st[0], st[1] = 1.0, 1.0
    guide = np.zeros(625, np.int64)
    with pytest.raises(ValueError, match="integrator_arg"):
        kernels.greedy_success(p, st, guide, 100, np.random.default_rng(0), None)
    assert kernels.greedy_success(p, st, guide, 100, np.random.default_rng(0),
                                  kernels.integrator_arg(p))[0] == lay.OK
