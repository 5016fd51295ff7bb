"""The task as a Gymnasium environment: the learner's task exactly, Gymnasium's conventions."""

import pickle
import subprocess
import sys
import warnings

import gymnasium as gym
import numpy as np
import pytest

import forcerl_cli  # noqa: F401  (registers forcerl/WallPush-v0)
from forcerl_cli import load_experiment
from forcerl_cli.envs import ENV_ID, WallPushEnv, WallPushVectorEnv
from forcerl_cli.errors import ConfigError, EvaluationError, ForcerlError
from forcerl_cli.registration import DEFAULT_EXPERIMENT, DEFAULT_MAX_EPISODE_STEPS
from forcerl_cli.rl.learning import AgentState, train
from forcerl_cli.sim import kernels
from forcerl_cli.sim import layouts as lay
from forcerl_cli.sim.model import inverse_kinematics

ROOT = __import__("pathlib").Path(__file__).resolve().parents[1]


def test_import_registers_without_loading_gymnasium_or_numba():
    code = ("import sys, forcerl_cli\n"
            "print(sorted(m for m in ('gymnasium', 'numba', 'mcap', 'rerun', 'numpy') "
            "if m in sys.modules))\n"
            "import gymnasium\n"
            "print('forcerl/WallPush-v0' in gymnasium.registry)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         cwd=ROOT, check=True)
    assert out.stdout.split("\n")[:2] == ["[]", "True"]


def test_make_with_experiment_and_overrides():
    env = gym.make(ENV_ID, experiment="fast", overrides=["wall.x1=0.55"],
                   observation="continuous")
    assert env.unwrapped.cfg.wall.x1 == 0.55
    assert env.unwrapped.cfg.name == "fast"
    assert env.action_space == gym.spaces.Discrete(37)
    obs, info = env.reset(seed=0)
    assert obs.dtype == np.float32 and obs.shape == (13,)
    assert env.observation_space.contains(obs)
    assert set(info) >= {"success", "x", "y", "vx", "vy", "fx", "fy", "in_recess", "blown_up"}


def test_bad_experiment_or_override_is_the_cli_error():
    with pytest.raises(ConfigError, match="did you mean 'alpha'"):
        gym.make(ENV_ID, experiment="fast", overrides=["learning.aplha=0.2"])
    with pytest.raises(ConfigError, match="no such experiment file"):
        WallPushEnv(experiment="no-such-preset")
    with pytest.raises(ConfigError, match="observation 'pixels'"):
        WallPushEnv(experiment="fast", observation="pixels")


def test_observation_spaces_and_info_describe_the_state():
    env = WallPushEnv(experiment="fast", observation="continuous")
    obs, info = env.reset(options={"q": (1.0, 1.0)})
    q1, q2 = 1.0, 1.0
    np.testing.assert_allclose(obs[:4], [np.cos(q1), np.sin(q1), np.cos(q2), np.sin(q2)],
                               rtol=1e-6)
    assert obs[6] == np.float32(info["x"]) and obs[7] == np.float32(info["y"])
    always_x = env.cfg.control.n_actions // 2
    for _ in range(env.horizon):
        obs, r, terminated, truncated, info = env.step(always_x)
        assert env.observation_space.contains(obs)
        if terminated:
            break
    assert info["success"] and terminated and info["in_recess"]
    assert obs[10] == np.float32(info["fx"]) and obs[12] == 1.0
    assert (info["fx"] > 0) == (info["x"] > env.cfg.wall.x2)  # the floor pushes back only
    assert r == pytest.approx(info["x"] + env.cfg.learning.success_bonus, abs=0.05)
    discrete = WallPushEnv(experiment="fast")
    s, dinfo = discrete.reset(options={"q": (1.0, 1.0)})
    assert isinstance(s, int) and 0 <= s < env.cfg.n_states and s == dinfo["state"]


def test_reset_seed_draws_the_learners_starts():
    env = WallPushEnv(experiment="thesis")
    env.reset(seed=5)
    rng = np.random.Generator(np.random.PCG64(5))
    st = np.zeros(lay.N_STATE)
    kernels.sample_start(kernels.pack(env.cfg), rng, st)
    np.testing.assert_array_equal(env.state, st)
    a, _ = env.reset(seed=5)
    b, _ = env.reset()
    c, _ = env.reset(seed=5)
    assert a == c and env.cfg.episodes.start_x_min <= env.reset()[1]["x"] < env.cfg.wall.x1
    assert b is not None


def test_reset_at_a_pose_inside_the_wall_is_refused():
    env = WallPushEnv(experiment="thesis")
    q = inverse_kinematics(env.cfg.arm, np.array([0.62, 0.2]))
    with pytest.raises(EvaluationError, match="inside the wall"):
        env.reset(options={"q": tuple(q)})
    with pytest.raises(ForcerlError, match="two joint angles"):
        env.reset(options={"q": "up"})


def episode_lengths(env, episodes=2, most=60):
    """Steps of each episode under action 0 (a push away from the wall: no success), and
    whether it ended truncated; None for an episode still running after ``most`` steps."""
    lengths = []
    env.reset(seed=0)
    for _ in range(episodes):
        for t in range(1, most + 1):
            _, _, terminated, truncated, _ = env.step(0)
            if terminated or truncated:
                lengths.append((t, truncated))
                break
        else:
            lengths.append(None)
        env.reset()
    return lengths


def test_truncation_after_episode_steps_or_max_episode_steps():
    env = WallPushEnv(experiment="thesis")
    assert env.spec is None and env.horizon == 30
    assert episode_lengths(env) == [(30, True)] * 2
    assert episode_lengths(WallPushEnv(experiment="thesis", max_episode_steps=3)) == [(3, True)] * 2


def test_default_experiment_is_fast_progress_and_the_registered_spec_carries_its_limit():
    assert DEFAULT_EXPERIMENT == "fast-progress" and WallPushEnv().cfg.name == "fast-progress"
    steps = load_experiment(DEFAULT_EXPERIMENT).episodes.steps
    assert gym.spec(ENV_ID).max_episode_steps == DEFAULT_MAX_EPISODE_STEPS == steps
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        env = gym.make(ENV_ID)
        assert env.unwrapped.cfg.name == "fast-progress"
        assert env.spec.max_episode_steps == steps
        assert episode_lengths(env, 3) == [(steps, True)] * 3


def test_make_honours_max_episode_steps():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        env = gym.make(ENV_ID, max_episode_steps=12)
        assert env.spec.max_episode_steps == 12
        assert episode_lengths(env) == [(12, True)] * 2
        env = gym.make(ENV_ID, experiment="thesis", max_episode_steps=7)
        assert episode_lengths(env) == [(7, True)] * 2
        # an experiment with other episodes.steps gets them when they are passed, unwarned
        env = gym.make(ENV_ID, experiment="thesis", max_episode_steps=30)
        assert env.spec.max_episode_steps == 30
        assert episode_lengths(env) == [(30, True)] * 2
        # Gymnasium's -1: no TimeLimit, and the made env leaves truncation to it
        env = gym.make(ENV_ID, max_episode_steps=-1)
        assert env.spec.max_episode_steps is None
        assert episode_lengths(env, 1) == [None]


def test_make_warns_when_the_registered_limit_is_not_the_experiments_steps():
    env = gym.make(ENV_ID, experiment="thesis")
    with pytest.warns(UserWarning, match=r"max_episode_steps = 6 .* episodes.steps = 30 of "
                      r"experiment 'thesis'; pass max_episode_steps=30") as caught:
        assert episode_lengths(env, 3) == [(6, True)] * 3
    assert len(caught) == 1  # once, not per episode


@pytest.mark.slow
def test_vector_env_keeps_the_single_envs_limit():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for mode in ("vector_entry_point", "sync"):
            vec = gym.make_vec(ENV_ID, num_envs=2, vectorization_mode=mode, max_episode_steps=12)
            vec.reset(seed=0)
            truncated = [vec.step(np.zeros(2, np.int64))[3].tolist() for _ in range(12)]
            assert truncated == [[False, False]] * 11 + [[True, True]], mode
        vec = gym.make_vec(ENV_ID, num_envs=2, vectorization_mode="vector_entry_point")
        assert vec.horizon == vec.spec.max_episode_steps == DEFAULT_MAX_EPISODE_STEPS
        vec = gym.make_vec(ENV_ID, num_envs=2, experiment="thesis", max_episode_steps=30)
        assert vec.horizon == vec.spec.max_episode_steps == 30
        assert WallPushVectorEnv(2, experiment="thesis").horizon == 30
    with pytest.warns(UserWarning, match="episodes.steps = 30 of experiment 'thesis'"):
        vec = gym.make_vec(ENV_ID, num_envs=2, experiment="thesis")
    assert vec.horizon == DEFAULT_MAX_EPISODE_STEPS


@pytest.mark.parametrize("observation", ["discrete", "continuous"])
def test_gymnasium_and_sb3_env_checkers(observation):
    from gymnasium.utils.env_checker import check_env

    env = gym.make(ENV_ID, experiment="fast", observation=observation, render_mode="rgb_array")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped)
    assert not caught, [str(w.message) for w in caught]
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*different from the unwrapped")
        check_env(env)
    sb3 = pytest.importorskip("stable_baselines3.common.env_checker")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        sb3.check_env(WallPushEnv(experiment="fast", observation=observation))
    assert not [w for w in caught if "forcerl" in str(w.filename)]


def test_render_draws_the_arm_and_the_wall():
    env = WallPushEnv(experiment="fast", render_mode="rgb_array")
    env.reset(options={"q": (1.0, 1.0)})
    img = env.render()
    assert img.shape == (256, 256, 3) and img.dtype == np.uint8
    colours = {tuple(c) for c in img.reshape(-1, 3)}
    assert (40, 70, 160) in colours and (90, 90, 90) in colours  # arm and wall
    env.reset(options={"q": (2.0, 1.0)})
    assert not np.array_equal(env.render(), img)
    assert WallPushEnv(experiment="fast").render() is None


def test_env_pickles_mid_episode():
    env = WallPushEnv(experiment="fast", observation="continuous")
    env.reset(seed=2)
    env.step(3)
    twin = pickle.loads(pickle.dumps(env))
    for a in (5, 18, 30):
        r1, r2 = env.step(a), twin.step(a)
        np.testing.assert_array_equal(r1[0], r2[0])
        assert r1[1:4] == r2[1:4]


@pytest.mark.parametrize("preset", ["fast", "thesis"])
def test_replaying_a_training_episode_gives_its_log_bit_for_bit(preset):
    cfg = load_experiment(preset)
    agent = AgentState.new(cfg, seed=4)
    log = np.concatenate([c.step_log for c in train(cfg, agent, 80 if preset == "fast" else 10)])
    env = WallPushEnv(cfg)
    L = lay
    bonus = cfg.learning.success_bonus
    checked_success = False
    for ep in np.unique(log[:, L.L_EPISODE]):
        rows = log[log[:, L.L_EPISODE] == ep]
        s, _ = env.reset(options={"q": (rows[0, L.L_Q1], rows[0, L.L_Q2])})
        for t, row in enumerate(rows):
            assert s == row[L.L_STATE]
            np.testing.assert_array_equal(env.state[:4], row[[L.L_Q1, L.L_Q2, L.L_DQ1,
                                                               L.L_DQ2]])
            s, r, terminated, truncated, info = env.step(int(row[L.L_ACTION]))
            success = row[L.L_SUCCESS] == 1.0
            assert info["success"] == success
            assert r == (row[L.L_REWARD] + bonus if success else row[L.L_REWARD])
            assert (info["x"], info["y"]) == (row[L.L_X], row[L.L_Y])
            ends = success and cfg.learning.terminal != "continue"
            assert terminated == ends and terminated == (t == len(rows) - 1 and ends)
            checked_success |= success
        assert terminated or truncated
    if preset == "fast":
        assert checked_success  # the replay covered a success step


@pytest.mark.parametrize("integrator", ["semi_implicit_euler",
                                        pytest.param("rk4", marks=pytest.mark.slow)])
def test_env_step_matches_learning_step_on_random_states(integrator):
    """env_step (integrator chosen at run time) equals learning_step (chosen when it is
    compiled, kernels.integrator_arg) bit for bit."""
    cfg = load_experiment({}, ["wall.side_walls=true", "learning.velocity_bins=3",
                               f"simulation.integrator={integrator}"])
    p = kernels.pack(cfg)
    rng = np.random.default_rng(1)
    ev, obs = np.zeros(lay.N_EV), np.zeros(lay.N_OBS)
    for _ in range(200):
        xy = np.array([rng.uniform(0.5, 0.66), rng.uniform(-0.15, 0.15)])
        try:
            q = inverse_kinematics(cfg.arm, xy)
        except Exception:
            continue
        st = np.array([*q, *rng.uniform(-2, 2, 2), float(rng.random() < 0.5),
                       float(rng.integers(0, 90))])
        twin = st.copy()
        a = int(rng.integers(0, 37))
        r, success, status = kernels.learning_step(p, st, a, kernels.integrator_arg(p))
        kernels.env_step(p, twin, a, cfg.simulation.substeps_per_step, False, ev, obs)
        np.testing.assert_array_equal(twin, st)
        assert (ev[lay.EV_REWARD], ev[lay.EV_SUCCESS] != 0, ev[lay.EV_STATUS]) == (
            r, success, status)
        assert ev[lay.EV_STATE] == kernels.state_index(p, st)


@pytest.mark.parametrize("observation", ["discrete", "continuous"])
def test_vector_env_equals_single_envs_seeded_alike(observation):
    n = 16
    kw = {"experiment": "fast", "observation": observation, "overrides": ["episodes.steps=4"],
          "max_episode_steps": 4}
    vec = gym.make_vec(ENV_ID, num_envs=n, vectorization_mode="vector_entry_point", **kw)
    assert isinstance(vec, WallPushVectorEnv)
    sync = gym.make_vec(ENV_ID, num_envs=n, vectorization_mode="sync", **kw)
    o1, i1 = vec.reset(seed=3)
    o2, i2 = sync.reset(seed=3)
    np.testing.assert_array_equal(o1, o2)
    rng = np.random.default_rng(0)
    ends = successes = 0
    for _ in range(40):
        # mostly +x, so that episodes end by success as well as by truncation
        a = np.where(rng.random(n) < 0.7, 18, rng.integers(0, 37, n))
        out1, out2 = vec.step(a), sync.step(a)
        for k in range(4):
            np.testing.assert_array_equal(out1[k], out2[k])
        for key, value in out2[4].items():
            np.testing.assert_array_equal(out1[4][key], value, err_msg=key)
        ends += out1[2].sum() + out1[3].sum()
        successes += out1[2].sum()
    assert successes > 0 and ends > successes


def test_vector_env_reset_at_poses_and_checker():
    vec = WallPushVectorEnv(4, experiment="fast")
    obs, info = vec.reset(options={"q": (1.0, 1.0)})
    assert len(set(obs.tolist())) == 1 and np.all(info["x"] == info["x"][0])
    q = inverse_kinematics(vec.cfg.arm, np.array([0.62, 0.2]))
    with pytest.raises(EvaluationError, match="inside the wall"):
        vec.reset(options={"q": tuple(q)})
    assert vec.observation_space.contains(obs)


# -- evaluation of any policy ---------------------------------------------------------------
def _same_starts(a, b, forces_exact=True):
    assert len(a.starts) == len(b.starts)
    for x, y in zip(a.starts, b.starts, strict=True):
        assert (x.index, x.q0, x.outcome, x.first_contact_s, x.recess_s, x.success_s) == (
            y.index, y.q0, y.outcome, y.first_contact_s, y.recess_s, y.success_s)
        if forces_exact:
            assert (x.peak_force_n, x.final_force_n) == (y.peak_force_n, y.final_force_n)
        else:
            assert x.peak_force_n == pytest.approx(y.peak_force_n, rel=1e-12)
            assert x.final_force_n == pytest.approx(y.final_force_n, rel=1e-12)
        assert (x.handover is None) == (y.handover is None)
        if x.handover is not None:
            assert x.handover.settling_s == y.handover.settling_s
            assert x.handover.steady_state_error_n == pytest.approx(
                y.handover.steady_state_error_n, rel=1e-9, abs=1e-12)


@pytest.fixture(scope="module")
def learned():
    cfg = load_experiment("fast")
    agent = AgentState.new(cfg)
    for _ in train(cfg, agent, 400):
        pass
    return cfg, agent.guide.copy()


def test_env_path_and_compiled_path_agree_for_the_table_and_baselines(learned):
    from forcerl_cli.evaluation.any_policy import evaluate_policy
    from forcerl_cli.evaluation.protocol import evaluate, parse_policy

    cfg, guide = learned
    greedy = parse_policy("greedy", 37)
    compiled = evaluate(cfg, greedy, guide=guide, n_starts=40)
    via_env = evaluate_policy(cfg, greedy, guide=guide, n_starts=40)
    _same_starts(compiled, via_env)
    assert compiled.successes > 0
    outcomes = {r.outcome for r in compiled.starts}
    table = evaluate_policy(cfg, lambda s: guide[s], n_starts=40, name="table")
    _same_starts(compiled, table)
    assert table.policy.name == "table" and table.success_ci95 == compiled.success_ci95
    for text in ("random", "constant:0", "constant:45"):
        b = parse_policy(text, 37)
        compiled_b = evaluate(cfg, b, n_starts=40)
        _same_starts(compiled_b, evaluate_policy(cfg, b, n_starts=40))
        outcomes |= {r.outcome for r in compiled_b.starts}
    assert len(outcomes) >= 3  # the comparison covers several outcome categories


@pytest.mark.slow
def test_env_path_hand_over_agrees_with_the_compiled_path(learned):
    from forcerl_cli.evaluation.any_policy import evaluate_policy
    from forcerl_cli.evaluation.protocol import evaluate, parse_policy

    cfg, guide = learned
    greedy = parse_policy("greedy", 37)
    compiled = evaluate(cfg, greedy, guide=guide, n_starts=12, hold_force=5.0)
    via_env = evaluate_policy(cfg, greedy, guide=guide, n_starts=12, hold_force=5.0)
    _same_starts(compiled, via_env, forces_exact=False)
    assert any(r.handover is not None for r in via_env.starts)


def test_sb3_style_predict_and_continuous_observations():
    from forcerl_cli.evaluation.any_policy import evaluate_policy
    from forcerl_cli.evaluation.protocol import evaluate, parse_policy

    cfg = load_experiment("thesis")

    class TowardsWall:
        """Pushes +x until the tool is past stage 1, then keeps pushing (SB3's predict)."""

        def predict(self, obs, deterministic=True):
            assert deterministic and obs.dtype == np.float32 and obs.shape == (13,)
            return np.array(18), None

    via_env = evaluate_policy(cfg, TowardsWall(), observation="continuous", n_starts=30)
    compiled = evaluate(cfg, parse_policy("constant:0", 37), n_starts=30)
    _same_starts(compiled, via_env)
    assert via_env.policy.name == "TowardsWall"
    assert via_env.summary()["success_rate"] == compiled.summary()["success_rate"]


def test_bad_policies_are_one_line_errors():
    from forcerl_cli.evaluation.any_policy import evaluate_policy, load_policy

    cfg = load_experiment("fast")
    with pytest.raises(EvaluationError, match="must be an integer in"):
        evaluate_policy(cfg, lambda obs: 99, n_starts=1)
    with pytest.raises(EvaluationError, match="callable obs -> action"):
        evaluate_policy(cfg, 42, n_starts=1)
    with pytest.raises(EvaluationError, match="lookup"):
        evaluate_policy(cfg, lambda obs: 0, n_starts=1, lookup="substep")
    with pytest.raises(EvaluationError, match="no module named"):
        load_policy("no_such_module_xyz:act")
    with pytest.raises(EvaluationError, match="MODULE:ATTR"):
        load_policy("justaname")


def test_cli_evaluates_a_python_policy_without_a_run(tmp_path, monkeypatch):
    import json

    from typer.testing import CliRunner

    from forcerl_cli.cli.main import app

    (tmp_path / "my_policies.py").write_text(
        "import numpy as np\n"
        "def push_right(obs):\n"
        "    return 18\n"
        "class Model:\n"
        "    def predict(self, obs, deterministic=True):\n"
        "        assert obs.shape == (13,)\n"
        "        return np.array(18 if obs[6] < 0.7 else 0), None\n"
        "model = Model()\n")
    monkeypatch.chdir(tmp_path)
    runner = CliRunner()
    exp = ROOT / "experiments" / "thesis.yaml"

    def run(*args):
        return runner.invoke(app, ["evaluate", "--experiment", str(exp), "--starts", "15",
                                   *args])

    res = run("--policy", "my_policies:push_right", "--json", "--baselines")
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout)
    base = json.loads(run("--policy", "constant:0", "--json").stdout)
    assert out["policy"] == "my_policies.push_right"
    assert out["outcomes"] == base["outcomes"] and out["successes"] == base["successes"]
    assert [b["policy"] for b in out["baselines"]] == ["random", "constant:0"]
    res = run("--policy", f"{tmp_path / 'my_policies.py'}:model", "--observation",
              "continuous", "--out", str(tmp_path))
    assert res.exit_code == 0, res.output
    assert "my_policies.model" in res.output
    assert list((tmp_path / "eval").iterdir())
    res = run("--policy", "my_policies:nothing")
    assert res.exit_code == 2 and "has no 'nothing'" in res.output
    res = runner.invoke(app, ["evaluate", str(tmp_path), "--policy", "my_policies:push_right"])
    assert res.exit_code == 2 and "without a run folder" in res.output


def test_vector_env_copies_may_run_their_own_parameters():
    vec = WallPushVectorEnv(3, experiment="fast")
    moved = WallPushEnv(experiment="fast", overrides=["wall.x1=0.55"])
    vec.params[1] = moved.params  # copy 1 gets the moved wall, the others keep theirs
    vec.reset(options={"q": (1.0, 1.0)})
    moved.reset(options={"q": (1.0, 1.0)})
    plain = WallPushEnv(experiment="fast")
    plain.reset(options={"q": (1.0, 1.0)})
    for _ in range(3):
        obs, reward, *_ = vec.step(np.full(3, 18))
        assert reward[1] == moved.step(18)[1]
        assert reward[0] == reward[2] == plain.step(18)[1]
    assert reward[1] != reward[0]
