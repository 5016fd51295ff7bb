"""The MuJoCo engine is the native one on the thesis task (docs/engines.md): the generated
scene is the arm of docs/model.md, free motion agrees to 1e-9 over 1 s, the push oracle meets
the wall, enters the opening and succeeds at the native substeps, the contact forces of
1,000 random learning steps agree, and training, evaluation and the run folder work on it."""

import json

import numpy as np
import pytest

mujoco = pytest.importorskip("mujoco", reason="the MuJoCo engine needs the extra: "
                             "pip install -e '.[mujoco]'")

from clirun import cli, invoke  # noqa: E402

from forcerl_cli import load_experiment  # noqa: E402
from forcerl_cli.config import ConfigError  # noqa: E402
from forcerl_cli.evaluation.handover import regulator_gains  # noqa: E402
from forcerl_cli.rl import learning  # noqa: E402
from forcerl_cli.sim import layouts as lay  # noqa: E402
from forcerl_cli.sim import model  # noqa: E402
from forcerl_cli.sim.compiled import CompiledArm, start_state  # noqa: E402
from forcerl_cli.sim.mujoco_kernels import NOTICE  # noqa: E402
from forcerl_cli.sim.mujoco_scene import ACTUATORS, scene_xml  # noqa: E402

ARMS = {"thesis": [], "appendix": ["arm.gravity=1.0"],
        "coulomb": ["arm.Fc1=0.3", "arm.Fc2=0.1"]}
"""the thesis arm; the appendix's light arm with gravity; the thesis arm with Coulomb friction"""


def _cfg(name="thesis", extra=(), engine="native"):
    preset = {"appendix": "thesis-appendix", "coulomb": "thesis"}.get(name, name)
    return load_experiment(preset, [*ARMS.get(name, []), *extra,
                                    f"simulation.engine={engine}"])


@pytest.mark.parametrize("name", sorted(ARMS))
def test_the_scene_is_the_arm_of_the_model(name):
    """MuJoCo's D(q), C(q, dq) dq + g(q) and tool Jacobian from the scene are the model's."""
    cfg = _cfg(name)
    m = mujoco.MjModel.from_xml_string(scene_xml(cfg))
    d = mujoco.MjData(m)
    assert [m.actuator(i).name for i in range(m.nu)] == list(ACTUATORS)
    rng = np.random.default_rng(3)
    for _ in range(50):
        q, dq = rng.uniform(-np.pi, np.pi, 2), rng.uniform(-3, 3, 2)
        d.qpos[:], d.qvel[:] = q, dq
        mujoco.mj_forward(m, d)
        D = np.zeros((2, 2))
        mujoco.mj_fullM(m, d, D)
        assert np.allclose(D, model.mass_matrix(cfg.arm, q), rtol=0, atol=1e-12)
        bias = model.coriolis_matrix(cfg.arm, q, dq) @ dq + model.gravity_vector(cfg.arm, q)
        assert np.allclose(d.qfrc_bias, bias, rtol=0, atol=1e-11)
        jac = np.zeros((3, 2))
        mujoco.mj_jacSite(m, d, jac, None, m.site("tool").id)
        assert np.allclose(jac[:2], model.jacobian(cfg.arm, q), rtol=0, atol=1e-12)
        assert np.allclose(d.actuator_length[:2], model.forward_kinematics(cfg.arm, q),
                           rtol=0, atol=1e-12)


def test_forcerl_scene_writes_a_file_mujoco_loads(tmp_path):
    out = tmp_path / "scene.xml"
    result = invoke("scene", "thesis", "wall.side_walls=true", "--out", out)
    assert result.exit_code == 0, result.output
    m = mujoco.MjModel.from_xml_path(str(out))
    assert m.nu == 4 and m.nv == 2
    walls = [m.geom(i) for i in range(m.ngeom) if m.geom(i).name.startswith(("stage", "side"))]
    assert len(walls) == 5
    assert all(np.allclose(g.solref, [-1e4, -30.0]) for g in walls)
    assert m.opt.integrator == mujoco.mjtIntegrator.mjINT_EULER
    assert m.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_EULERDAMP
    assert np.allclose(m.dof_armature, [0.167, 0.019]) and np.allclose(m.dof_damping, [3, 0.6])
    assert not m.dof_frictionloss.any()
    coulomb = mujoco.MjModel.from_xml_string(scene_xml(_cfg("coulomb")))
    assert np.allclose(coulomb.dof_frictionloss, [0.3, 0.1])


@pytest.mark.parametrize("name", sorted(ARMS))
def test_free_motion_agrees_to_1e9_over_one_second(name):
    """Away from the wall (no contact in the native run), a constant tool force: the same
    semi-implicit Euler trajectory, Coulomb friction and gravity included."""
    cfg = _cfg(name)
    native, mj = CompiledArm(cfg), CompiledArm(_cfg(name, engine="mujoco"))
    st = start_state((1.0, 1.0), (0.5, -0.3))
    n = round(1.0 / cfg.simulation.dt)
    quarter = (cfg.control.n_actions - 1) // 4
    for action in (0, quarter, 3 * quarter):  # -x, -y, +y
        a, b = (arm.rollout(None, n, policy=lay.POLICY_CONSTANT, action=action, record=True,
                            rng=np.random.default_rng(0), state=st) for arm in (native, mj))
        assert not a.record["fx"].any() and not a.record["fy"].any()
        for col in ("q1", "q2", "dq1", "dq2", "x", "y", "vx", "vy"):
            assert np.abs(a.record[col] - b.record[col]).max() < 1e-9, col
        assert np.abs(a.state[:4] - b.state[:4]).max() < 1e-9
        assert np.abs(a.state[:4] - st[:4]).max() > 0.1  # it moved


def _oracle(engine):
    cfg = _cfg(engine=engine)
    arm = CompiledArm(cfg)
    return arm.rollout((1.0, 1.0), 3000, policy=lay.POLICY_CONSTANT,
                       action=(cfg.control.n_actions - 1) // 2, rng=np.random.default_rng(0),
                       record=True).summary


def test_the_push_oracle_meets_enters_and_succeeds_when_natively():
    """Always +x from q = (1, 1): first contact and success within 5 ms of the native
    engine (0.782 s and 1.404 s), entry into the opening within 20 ms (1.049 s)."""
    native, mj = _oracle("native"), _oracle("mujoco")
    assert (native.first_contact, native.recess, native.success) == (782, 1049, 1404)
    assert abs(mj.first_contact - native.first_contact) <= 5
    assert abs(mj.success - native.success) <= 5
    assert abs(mj.recess - native.recess) <= 20
    assert mj.status == lay.OK and abs(mj.peak_force - native.peak_force) < 1e-6


def test_contact_forces_of_1000_random_learning_steps_agree():
    """From random states (start poses, speeds up to 2 rad/s, the latch either way), one
    random action each: every substep's contact force within 1e-9 N, the latch and the
    success counter equal."""
    cfg = _cfg("thesis", ["wall.side_walls=true"])
    native, mj = CompiledArm(cfg), CompiledArm(_cfg("thesis", ["wall.side_walls=true"],
                                                    engine="mujoco"))
    rng = np.random.default_rng(11)
    worst, contacts = 0.0, 0
    for _ in range(1000):
        q = native.sample_start(rng)
        if rng.random() < 0.5:  # near or inside the opening too
            q = tuple(model.inverse_kinematics(cfg.arm, np.array(
                [rng.uniform(0.55, 0.66), rng.uniform(-0.12, 0.12)])))
        st = start_state(q, rng.uniform(-2, 2, 2))
        st[lay.S_IN_RECESS] = float(rng.random() < 0.3)
        action = np.array([rng.integers(cfg.control.n_actions)])
        a, b = native.replay(st, action).record, mj.replay(st, action).record
        worst = max(worst, np.abs(a["fx"] - b["fx"]).max(), np.abs(a["fy"] - b["fy"]).max())
        contacts += int((a["fx"] > 0).sum())
        assert np.array_equal(a["in_recess"], b["in_recess"])
        assert np.array_equal(a["hold"], b["hold"])
    assert worst < 1e-9 and contacts > 3000


PERTURBED = {
    "payload": ["perturbation.payload_mass_scale=1.5", "perturbation.payload_inertia_scale=2"],
    "wall": ["perturbation.wall_x_offset=-0.02", "perturbation.wall_tilt=5",
             "perturbation.wall_stiffness_scale=0.5", "perturbation.wall_friction=0.2"],
    "command": ["perturbation.delay=20", "perturbation.force_angle_error=3",
                "perturbation.force_error=0.1", "perturbation.viscous_scale=1.5"],
    "sensing": ["perturbation.angle_noise=0.01", "perturbation.velocity_quantum=0.01"],
}


@pytest.mark.parametrize("name", sorted(PERTURBED))
def test_perturbations_mean_the_same_on_mujoco(name):
    """The greedy table of a short natively trained run and the push oracle under fixed
    perturbations (folded into the scene, or terms of their own): the same events and
    forces on both engines, start by start."""
    extra = PERTURBED[name]
    cfg = load_experiment("fast", extra)
    agent = learning.AgentState.new(cfg)
    list(learning.train(cfg, agent, 20))
    arms = [CompiledArm(load_experiment("fast", [*extra, f"simulation.engine={e}"]))
            for e in ("native", "mujoco")]
    for q, policy in (((1.0, 1.0), lay.POLICY_CONSTANT), ((0.9, 1.3), lay.POLICY_GUIDE)):
        a, b = (arm.rollout(q, 3000, policy=policy, guide=agent.guide, action=18,
                            rng=np.random.default_rng(5), record=True) for arm in arms)
        assert a.summary[:4] == b.summary[:4] and a.summary.stage1 == b.summary.stage1
        assert np.abs(a.record["fx"] - b.record["fx"]).max() < 1e-6
        assert np.abs(a.record["q1"] - b.record["q1"]).max() < 1e-9


@pytest.mark.parametrize("extra", [[], ["perturbation.wall_x_offset=[-0.02, 0.02]",
                                         "perturbation.payload_mass_scale=[0.8, 1.2]",
                                         "perturbation.delay=[0, 20]"]],
                         ids=["plain", "randomised"])
def test_training_on_mujoco_learns_the_native_table(extra):
    """The same seed trains the same episodes on both engines (with ranged perturbations
    too: a scene per episode's draw): the same outcomes, the Q-table within 1e-9."""
    tables, outcomes = [], []
    for engine in ("native", "mujoco"):
        cfg = load_experiment("fast", [*extra, f"simulation.engine={engine}"])
        agent = learning.AgentState.new(cfg)
        chunks = list(learning.train(cfg, agent, 60))
        tables.append(agent.Q)
        outcomes.append(np.concatenate([c.episodes["steps"] for c in chunks]))
    assert np.array_equal(outcomes[0], outcomes[1])
    assert np.abs(tables[0] - tables[1]).max() < 1e-9


def _env_oracle(engine):
    """The push oracle through the env (``advance``, one step duration at a time): (first
    contact, latch, success) [substeps], the rewards and observations of its 30 steps."""
    from forcerl_cli.envs.wallpush import WallPushEnv

    env = WallPushEnv(experiment="thesis", observation="continuous",
                      overrides=[f"simulation.engine={engine}"])
    env.reset(seed=0, options={"q": (1.0, 1.0)})
    events, rewards, obs = [-1, -1, -1], [], []
    n = env.cfg.simulation.substeps_per_step
    for t in range(30):
        e = env.advance((env.cfg.control.n_actions - 1) // 2, n)
        rewards.append(e.reward)
        obs.append(env.current_observation())
        for i, k in enumerate((e.contact_k, e.recess_k, e.success_k)):
            if events[i] < 0 <= k:
                events[i] = int(t * n + k)
    return events, np.array(rewards), np.array(obs)


def test_the_env_on_mujoco_reproduces_the_push_oracle():
    """``simulation.engine=mujoco`` in the env: the push oracle's first contact, entry and
    success at the native substeps (782, 1049, 1404), the same rewards and observations."""
    native, mj = _env_oracle("native"), _env_oracle("mujoco")
    assert native[0] == [782, 1049, 1404]
    assert abs(mj[0][0] - 782) <= 5 and abs(mj[0][2] - 1404) <= 5
    assert abs(mj[0][1] - 1049) <= 20
    assert np.abs(native[1] - mj[1]).max() < 1e-9
    assert np.abs(native[2] - mj[2]).max() < 1e-6


def _regulated(engine, st, n, f0):
    cfg = _cfg("thesis", (), engine)
    out = CompiledArm(cfg).regulate(st.copy(), n, first_substep=7, f_ref=5.0,
                                    gains=regulator_gains(cfg), f_measured=f0)
    return out.status, np.column_stack([out.record[c] for c in ("t", "q1", "dq1", "fx", "fcx",
                                                                "fcy")])


def test_the_force_regulator_on_mujoco_is_the_native_one():
    """The PI hand-over from 12 random states of the native push oracle (free, on stage 1,
    in the opening, on the floor), 1.5 s each: the same substeps, the contact force and
    the commands within 1e-10 N (they agree to about 3e-12 N)."""
    cfg = _cfg()
    push = CompiledArm(cfg).rollout((1.0, 1.0), 3000, policy=lay.POLICY_CONSTANT,
                                    action=(cfg.control.n_actions - 1) // 2,
                                    rng=np.random.default_rng(0), record=True).record
    rng = np.random.default_rng(11)
    touched = 0
    for j in sorted(rng.choice(np.arange(700, 3000), 12, replace=False)):
        st = start_state((push["q1"][j], push["q2"][j]), (push["dq1"][j], push["dq2"][j]))
        st[lay.S_IN_RECESS] = push["in_recess"][j]
        f0 = float(push["fx"][j])
        (s_n, native), (s_m, mj) = _regulated("native", st, 1500, f0), _regulated(
            "mujoco", st, 1500, f0)
        assert s_n == s_m == lay.OK and native.shape == mj.shape == (1500, 6)
        assert np.array_equal(native[:, 0], mj[:, 0])
        assert np.abs(native[:, 3] - mj[:, 3]).max() < 1e-10
        assert np.abs(native[:, 4:] - mj[:, 4:]).max() < 1e-10
        touched += bool(native[:, 3].any())
    assert touched >= 10  # the regulator pressed on the wall, not in free motion


@pytest.mark.parametrize("where", [["--start", "1,1"], ["--starts", "6"]])
def test_hold_force_on_mujoco_settles_as_natively(where, tmp_path, monkeypatch):
    """``forcerl evaluate --hold-force 5 --engine mujoco``: the same hand-overs, settling
    times and overshoots as natively (within 1e-9 s / 1e-9 N)."""
    monkeypatch.chdir(tmp_path)  # a single --start is traced into ./eval.mcap
    runs = {}
    for engine in ("native", "mujoco"):
        result = invoke("evaluate", "--experiment", "fast", "--policy", "constant:0", *where,
                        "--hold-force", "5", "--engine", engine, "--json")
        assert result.exit_code == 0, result.output
        runs[engine] = json.loads(result.stdout)
    a, b = runs["native"], runs["mujoco"]
    assert b["engine"].startswith("mujoco") and a["handovers"] == b["handovers"] >= 1
    assert a["settled"] == b["settled"] and a["successes"] == b["successes"]
    for key in ("median_settling_s", "median_overshoot_n", "median_time_to_success_s"):
        assert abs(a[key] - b[key]) < 1e-9, key
    if "steady_state_error_n" in a:
        assert abs(a["steady_state_error_n"] - b["steady_state_error_n"]) < 1e-9
        assert abs(a["final_force_n"] - b["final_force_n"]) < 1e-9


def test_rk4_is_refused_on_mujoco_in_one_line():
    with pytest.raises(ConfigError, match="semi_implicit_euler only"):
        load_experiment("thesis", ["simulation.engine=mujoco", "simulation.integrator=rk4"])


@pytest.mark.parametrize("threads", [1, 2])
def test_the_vector_env_on_mujoco_steps_as_the_native_one(threads):
    """8 copies, 50 random steps with autoresets: the same observations, flags and rewards
    (within 1e-12) as the native vector env, copy after copy or on 2 threads."""
    from forcerl_cli.envs.vector import WallPushVectorEnv

    runs = []
    for engine in ("native", "mujoco"):
        env = WallPushVectorEnv(8, experiment="fast", threads=threads,
                                overrides=[f"simulation.engine={engine}"])
        env.reset(seed=list(range(8)))
        rng = np.random.default_rng(0)
        runs.append([tuple(np.copy(v) for v in env.step(rng.integers(0, 37, 8))[:4])
                     for _ in range(50)])
    ends = 0
    for (o1, r1, te1, tr1), (o2, r2, te2, tr2) in zip(*runs, strict=True):
        assert np.array_equal(o1, o2) and np.array_equal(te1, te2)
        assert np.array_equal(tr1, tr2) and np.abs(r1 - r2).max() < 1e-12
        ends += int(te1.sum() + tr1.sum())
    assert ends > 0  # autoresets happened


def test_without_mujoco_the_engine_names_the_install(tmp_path):
    """With MuJoCo not importable, choosing it is one line naming the extra, exit 2."""
    import subprocess
    import sys

    code = ("import sys; sys.modules['mujoco'] = None\n"
            "from forcerl_cli.cli.main import main\n"
            "sys.argv = ['forcerl', 'validate', 'thesis', 'simulation.engine=mujoco']\nmain()")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         cwd=tmp_path)
    assert out.returncode == 2, out.stderr
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and "pip install -e '.[mujoco]'" in lines[0], out.stderr


@pytest.mark.slow
def test_a_native_table_is_tested_on_mujoco_and_the_run_records_its_engine(tmp_path):
    """``forcerl train ... simulation.engine=mujoco`` records the engine and its version;
    ``forcerl evaluate RUN --engine`` tests a run on the other engine, written apart."""
    out = cli("train", "fast", "-n", "30", "simulation.engine=mujoco", "evaluation.starts=5",
              cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    run = next((tmp_path / "runs" / "fast").iterdir())
    info = json.loads((run / "run.json").read_text())
    assert info["engine"] == f"mujoco {mujoco.__version__}"
    for engine in ("native", "mujoco"):
        result = invoke("evaluate", run, "--engine", engine, "--starts", "5", "--json")
        assert result.exit_code == 0, result.output
    native = json.loads((run / "eval" / "greedy" / "summary.json").read_text())
    on_mj = json.loads((run / "eval" / "greedy-mujoco" / "summary.json").read_text())
    assert on_mj["engine"] == info["engine"] and "engine" not in native
    assert on_mj["successes"] == native["successes"]
    bad = invoke("evaluate", run, "--engine", "bullet")
    assert bad.exit_code == 2 and "--engine" in bad.stderr and "native, mujoco" in bad.stderr


@pytest.mark.slow
def test_robustness_on_mujoco_matches_native_condition_by_condition(tmp_path):
    """``forcerl robustness RUN --engine mujoco``: the shipped suite (every perturbation
    level and combination) on MuJoCo gives the natively measured rates, written apart."""
    out = cli("train", "fast", "-n", "40", "evaluation.starts=3", cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    run = next((tmp_path / "runs" / "fast").iterdir())
    summaries = {}
    for engine in ("native", "mujoco"):
        result = invoke("robustness", run, "--engine", engine, "--starts", "4", "--duration",
                        "2", "--json")
        assert result.exit_code == 0, result.output
        summaries[engine] = json.loads(result.stdout)
        assert summaries[engine]["engine"] == engine
    a, b = (summaries[e]["columns"][0]["conditions"] for e in ("native", "mujoco"))
    assert len(a) > 10 and a == b
    assert (run / "robustness" / "default-mujoco" / "summary.json").is_file()


def test_a_cold_cache_is_announced_in_one_line_a_warm_one_not(tmp_path):
    """Before the MuJoCo loops compile (no cached loop of the current sources), one line
    says why the command waits; with them cached (the tests above), nothing."""
    import os
    import subprocess
    import sys

    code = ("from forcerl_cli.sim import kernel_cache, mujoco_kernels\n"
            "kernel_cache.announce_with(print)\n"
            "mujoco_kernels.announce_if_cold()\nmujoco_kernels.announce_if_cold()\n")
    CompiledArm(_cfg(engine="mujoco"))  # the loops of this process are cached by now
    for cold, env in ((True, dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path))),
                      (False, dict(os.environ))):
        out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                             env=env)
        assert out.returncode == 0, out.stderr
        lines = out.stdout.splitlines()
        assert lines == ([NOTICE] if cold else []), (cold, out.stdout)
