"""The spatial arm's physics (sim/spatial.py and its kernels): what a user of the Panda task
relies on.  One compiled build serves every test (the arms share numba's kernels)."""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np
import pytest

from forcerl_cli.config.spatial import SpatialConfig
from forcerl_cli.sim import spatial_reference as ref
from forcerl_cli.sim.layouts import BLOWN_UP, OK
from forcerl_cli.sim.spatial import SpatialArm

ABOVE = (0.58, -0.02, 0.30)
"""above the default opening's centre (plate (0.55, 0, 0.25), opening (0.03, -0.02))"""
BESIDE = (0.50, 0.05, 0.30)
"""above the plate, 5 cm from the opening's edge"""


def config(**scene) -> SpatialConfig:
    cfg = SpatialConfig()
    return dataclasses.replace(cfg, scene=dataclasses.replace(cfg.scene, **scene))


@pytest.fixture(scope="module")
def arm() -> SpatialArm:
    return SpatialArm(SpatialConfig(), n_copies=2)


def push(arm: SpatialArm, force, steps: int):
    """``steps`` steps of one constant force (3,) on every copy; the last step's results and
    whether each copy succeeded at some step."""
    forces = np.tile(np.asarray(force, dtype=np.float64), (arm.n, 1))
    ever = np.zeros(arm.n, dtype=bool)
    first = np.full(arm.n, -1)
    for k in range(steps):
        r, s, st = arm.step(forces)
        first[s & ~ever] = k
        ever |= s
        assert (st == OK).all()
    return ever, first


def test_at_rest_with_gravity_compensation_the_tool_does_not_drift(arm):
    arm.reset(0, arm.tool_home())
    arm.reset(1, ABOVE)
    start = [arm.tool_position(i) for i in range(2)]
    push(arm, (0.0, 0.0, 0.0), 20)  # 1 s
    for i in range(2):
        assert np.linalg.norm(arm.tool_position(i) - start[i]) < 1e-3


def test_a_cartesian_force_moves_the_tool_along_it_and_the_posture_holds(arm):
    home = arm.info.home
    for direction in ((1, 0, 0), (0, -1, 0), (0, 0, 1), (-1, 1, 0)):
        arm.reset(0, arm.tool_home())
        arm.reset(1, arm.tool_home())
        x0 = arm.tool_position(0)
        f = 10.0 * np.asarray(direction, dtype=np.float64) / np.linalg.norm(direction)
        push(arm, f, 4)  # 0.2 s
        moved = arm.tool_position(0) - x0
        assert moved @ f / (np.linalg.norm(moved) * 10.0) > 0.98  # along the force
        assert np.linalg.norm(moved) > 0.015  # about force / tool_damping, once accelerated
        q = arm.datas[0].qpos[arm.info.qadr]
        J = np.zeros((3, arm.model.nv))
        mujoco.mj_jacSite(arm.models[0], arm.datas[0], J, None, arm.info.site)
        J = J[:, arm.info.dofs]
        null = np.eye(len(q)) - np.linalg.pinv(J) @ J  # the redundant motions
        assert np.linalg.norm(null @ (q - home)) < 0.05  # rad


def test_pressing_on_the_plate_gives_the_commanded_normal_force_and_no_success(arm):
    arm.reset(0, BESIDE)
    arm.reset(1, BESIDE)
    ever, _ = push(arm, (0.0, 0.0, -10.0), 30)
    applied, contact, floor = arm.last_forces(0)
    assert np.allclose(applied, (0.0, 0.0, -10.0))
    assert contact[2] == pytest.approx(10.0, rel=0.1)  # quasi-static: the plate holds F
    assert floor == 0.0 and not ever.any()  # beside the opening: never the floor
    assert arm.carry(0)["latch"] == 0.0


def test_pushed_down_above_the_opening_the_tool_latches_and_succeeds(arm):
    arm.reset(0, ABOVE)
    arm.reset(1, ABOVE)
    ever, first = push(arm, (0.0, 0.0, -10.0), 20)
    assert ever.all() and arm.carry(0)["latch"] == 1.0
    assert ((first + 1) * 0.05 <= 0.8).all()  # measured: 0.65 s (5 cm at ~0.17 m/s, 0.1 s hold)
    _, _, floor = arm.last_forces(0)
    assert floor == pytest.approx(10.0, rel=0.1)


def test_a_peg_in_hole_clearance_of_1_mm_is_passable_straight_down():
    tight = SpatialArm(config(clearance=0.001), n_copies=1)
    tight.reset(0, ABOVE)
    ever, _ = push(tight, (0.0, 0.0, -10.0), 30)
    assert ever.all()


def test_discrete_actions_are_forces_along_sphere_directions_both_poles_among_them(arm):
    d = arm.directions
    assert d.shape == (26, 3) and np.allclose(np.linalg.norm(d, axis=1), 1.0)
    assert np.allclose(d[0], (0, 0, 1)) and np.allclose(d[-1], (0, 0, -1))
    assert np.allclose(arm.forces_of(np.array([25, 0])), [[0, 0, -10], [0, 0, 10]])
    clipped = arm.forces_of(np.array([[30.0, 40.0, 0.0], [1.0, 0.0, 0.0]]))
    assert np.allclose(clipped, [[6.0, 8.0, 0.0], [1.0, 0.0, 0.0]])  # norm <= force


def test_ik_puts_the_tool_at_the_start_within_1_mm(arm):
    rng = np.random.default_rng(3)
    for _ in range(20):
        start = arm.sample_start(rng)
        arm.reset(0, start)
        assert np.linalg.norm(arm.tool_position(0) - start) < 1e-3
        assert not arm.datas[0].qvel.any()


def test_the_compiled_step_is_the_reference_step(arm):
    """Kernel and reference from one state, over 16 steps (400 substeps) with contact and a
    command delay."""
    arm.set_draw(1, {"delay": 0.02})  # the command starts 10 substeps late
    arm.reset(0, ABOVE)
    arm.reset(1, ABOVE)
    twin = mujoco.MjData(arm.models[1])
    mujoco.mj_copyData(twin, arm.models[1], arm.datas[1])
    carry = arm.C[1].copy()
    copy = ref.Copy(arm.models[1], twin, arm.P[1], carry, arm.info.dofs, arm.info.qadr,
                    arm.info.home)
    rng = np.random.default_rng(0)
    contact = False
    for k in range(16):
        f = np.array([0.0, 0.0, -10.0]) if k < 13 else 10.0 * arm.directions[rng.integers(26)]
        r, s, st = arm.step(np.stack([f, f]))
        r_ref, s_ref, st_ref = ref.learning_step(copy, f)
        assert r[1] == pytest.approx(r_ref, abs=1e-12) and s[1] == s_ref and st[1] == st_ref
        assert np.allclose(arm.datas[1].qpos, twin.qpos, rtol=0, atol=1e-12)
        assert np.allclose(arm.datas[1].qvel, twin.qvel, rtol=0, atol=1e-10)
        assert np.allclose(arm.C[1], carry, rtol=0, atol=1e-9)
        contact = contact or twin.ncon > 0
        out = np.zeros((2, arm.n_obs))
        arm.observe(out)
        assert np.allclose(out[1], ref.observe(copy), rtol=0, atol=1e-9)
    arm.set_draw(1, None)
    assert contact


def test_the_stepped_model_leaves_out_the_robots_geoms_and_moves_as_the_whole_scene(arm):
    """The kernels step ``models[i]`` (no robot geoms, Euler, for speed): under one sequence of
    joint torques and a push into the plate, it moves, senses and touches as the whole scene
    (implicitfast), bit for bit."""
    full, lean = arm.model, arm.models[0]
    assert {lean.geom(g).name for g in range(lean.ngeom)} < {
        full.geom(g).name for g in range(full.ngeom)}
    assert lean.ngeom == 1 + full.npair  # the tool and the scene's geoms
    assert full.opt.integrator == mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    assert lean.opt.integrator == mujoco.mjtIntegrator.mjINT_EULER  # its step here, cheaper
    datas = [mujoco.MjData(m) for m in (full, lean)]
    q, _ = arm.ik(np.array(BESIDE))
    rng = np.random.default_rng(1)
    contact = False
    for d, m in zip(datas, (full, lean), strict=True):
        d.qpos[arm.info.qadr] = q
        mujoco.mj_forward(m, d)
    tool = [m.body("forcerl_tool").id for m in (full, lean)]
    for k in range(400):
        tau = rng.normal(0.0, 2.0, full.nv)
        for d, m, b in zip(datas, (full, lean), tool, strict=True):
            d.qfrc_applied[:] = tau
            d.xfrc_applied[b, 2] = -15.0  # down onto the plate
            mujoco.mj_step(m, d)
        a, b = datas
        for name in ("qpos", "qvel", "qacc", "sensordata", "site_xpos"):
            assert np.array_equal(getattr(a, name), getattr(b, name)), (k, name)
        assert a.ncon == b.ncon
        contact = contact or a.ncon > 0
    assert contact


def test_same_starts_and_actions_give_the_same_run_bit_for_bit_and_a_state_resumes_it(arm):
    other = SpatialArm(SpatialConfig(), n_copies=2)

    def run(a, steps, seed):
        rng = np.random.default_rng(seed)
        out = np.zeros((2, a.n_obs))
        for _ in range(steps):
            a.step(rng.integers(0, 26, 2))
        a.observe(out)
        return out

    for a in (arm, other):
        a.reset(0, ABOVE)
        a.reset(1, BESIDE)
    first = run(arm, 8, 5)
    assert np.array_equal(first, run(other, 8, 5))
    saved = [arm.state(i) for i in range(2)]
    later = run(arm, 6, 6)
    for i in range(2):
        other.set_state(i, saved[i])
    assert np.array_equal(later, run(other, 6, 6))


def test_a_tool_faster_than_max_tool_speed_ends_as_blown_up():
    cfg = SpatialConfig()
    fast = SpatialArm(dataclasses.replace(
        cfg, simulation=dataclasses.replace(cfg.simulation, max_tool_speed=0.05)), n_copies=1)
    fast.reset(0, ABOVE)
    statuses = [int(fast.step(np.array([[0.0, 0.0, -10.0]]))[2][0]) for _ in range(3)]
    assert BLOWN_UP in statuses


@pytest.mark.parametrize("reward", ["depth", "progress"])
def test_a_blown_up_step_pays_a_finite_reward_under_progress_the_value_of_never_succeeding(
        reward):
    cfg = SpatialConfig()
    cfg = dataclasses.replace(
        cfg, simulation=dataclasses.replace(cfg.simulation, max_tool_speed=0.05),
        learning=dataclasses.replace(cfg.learning, algorithm="ppo", reward=reward, gamma=0.99))
    fast = SpatialArm(cfg, n_copies=1)
    fast.reset(0, ABOVE)
    for _ in range(3):
        r, _, status = fast.step(np.array([[0.0, 0.0, -10.0]]))
        if status[0] == BLOWN_UP:
            break
    assert status[0] == BLOWN_UP and np.isfinite(r[0])
    if reward == "progress":
        assert r[0] == pytest.approx(-0.1 / (1 - 0.99))


def test_an_unreachable_start_is_one_config_error(arm):
    from forcerl_cli.errors import ConfigError

    with pytest.raises(ConfigError, match="cannot reach"):
        arm.reset(0, (3.0, 0.0, 0.3))
    with pytest.raises(ConfigError, match="inside the plate"):
        arm.reset(0, (0.45, 0.0, 0.255))  # the sphere's centre 5 mm above the top


def test_surface_task_pressing_at_an_angle_slides_in_band_and_succeeds():
    cfg = config(task="surface")
    cfg = dataclasses.replace(cfg, control=dataclasses.replace(cfg.control, force=15.0))
    surface = SpatialArm(cfg, n_copies=1)
    normal = -surface.directions[:, 2] * 15.0
    slide = int(np.argmin(np.abs(normal - cfg.scene.target_force)))  # 10.2 N into the plate
    surface.reset(0, (0.55, 0.0, 0.29))
    landed, succeeded, slid = False, False, 0.0
    for _ in range(40):
        landed = landed or surface.carry(0)["floor_force"] > 0.0
        _, s, st = surface.step(np.array([slide if landed else len(normal) - 1]))
        assert st[0] == OK
        slid = max(slid, surface.carry(0)["slid"])
        succeeded = succeeded or bool(s[0])
    assert succeeded and slid >= cfg.scene.slide_distance  # measured: after 1.35-1.55 s
    _, contact, _ = surface.last_forces(0)
    assert contact[2] == pytest.approx(normal[slide], rel=0.1)  # steady contact, no hopping


def test_a_draw_moves_the_plate_and_set_draw_is_the_same_as_a_drawn_arm():
    draw = {"plate_offset": -0.01, "friction_scale": 0.5, "stiffness_scale": 2.0}
    drawn = SpatialArm(SpatialConfig(), n_copies=1, draw=draw)
    plain = SpatialArm(SpatialConfig(), n_copies=2)
    plain.set_draw(1, draw)
    for a in (drawn, plain):
        for i in range(a.n):
            a.reset(i, BESIDE)
        push(a, (0.0, 0.0, -10.0), 12)
    on_top = 0.25 + 0.012  # the plate's top and the tool's radius
    assert plain.tool_position(0)[2] == pytest.approx(on_top, abs=1e-3)
    assert plain.tool_position(1)[2] == pytest.approx(on_top - 0.01, abs=1e-3)  # 1 cm lower
    assert np.array_equal(plain.state(1), drawn.state(0))


def test_sensor_noise_enters_the_observation_only():
    noisy = SpatialArm(SpatialConfig(), n_copies=2)
    noisy.set_draw(1, {"joint_noise": 0.01, "velocity_noise": 0.1, "ft_noise": 1.0})
    for i in range(2):
        noisy.reset(i, BESIDE)
    out = np.zeros((2, noisy.n_obs))
    for _ in range(6):
        noisy.step(np.full(2, 25))
    noisy.observe(out)
    assert np.array_equal(noisy.state(0), noisy.state(1))  # the same physics
    nj = noisy.n_joints
    error = out[1] - out[0]
    assert 0.0 < np.std(error[:nj]) < 0.03 and 0.0 < np.std(error[nj:2 * nj]) < 0.3
    assert np.array_equal(error[2 * nj:2 * nj + 6], np.zeros(6))  # tool pose: no noise
    assert 0.0 < np.abs(error[2 * nj + 6:2 * nj + 9]).max() < 5.0  # wrist forces noised


def test_forcerl_scene_writes_the_spatial_scene_mujoco_loads(tmp_path):
    from clirun import invoke

    out = tmp_path / "panda.xml"
    result = invoke("scene", "panda", "--out", out)
    assert result.exit_code == 0, result.output
    m = mujoco.MjModel.from_xml_path(str(out))
    built = SpatialArm(SpatialConfig(), n_copies=1).model
    assert (m.nbody, m.ngeom, m.npair, m.nsensor) == (built.nbody, built.ngeom, built.npair,
                                                       built.nsensor)
    assert np.allclose(m.pair_solref, built.pair_solref) and m.opt.cone == built.opt.cone
