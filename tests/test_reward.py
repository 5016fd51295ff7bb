"""The env's reward (``learning.reward``): the compiled one equals its reference, the vector env
pays what single envs pay, finishing beats never finishing, and agents learn the default."""

from __future__ import annotations

import csv
import math

import gymnasium as gym
import numpy as np
import pytest
from clirun import invoke

from forcerl_cli import load_experiment
from forcerl_cli.config.sections import REWARD_STEP_COST
from forcerl_cli.envs import WallPushEnv
from forcerl_cli.envs.vector import WallPushVectorEnv
from forcerl_cli.evaluation.any_policy import evaluate_policy
from forcerl_cli.registration import ENV_ID
from forcerl_cli.rl.task import potential, step_reward
from forcerl_cli.sim import kernels
from forcerl_cli.sim import layouts as lay

CASES = {
    "progress": ("fast-progress", []),
    "sparse": ("fast-progress", ["learning.reward=sparse"]),
    "furthest_x": ("fast", []),
    "progress, tilted wall": ("fast-progress", ["perturbation.wall_tilt=-6"]),
    "progress, success continues": ("fast-progress", ["learning.terminal=continue",
                                                      "learning.gamma=0.9"]),
}


def aim(obs):
    """Towards a point behind the recess floor (continuous observation: obs[6:8] = x, y)."""
    theta = math.atan2(-obs[7], 0.68 - obs[6])
    return round(18 + theta * 18 / math.pi)


@pytest.mark.parametrize("case", list(CASES))
def test_env_reward_equals_the_reference(case):
    experiment, overrides = CASES[case]
    env = WallPushEnv(experiment=experiment, overrides=overrides, observation="continuous",
                      max_episode_steps=6)
    cfg = env.cfg
    rng = np.random.default_rng(1)
    successes = steps = 0
    for episode in range(60):
        obs, info = env.reset(seed=episode)
        for _ in range(6):
            a = aim(obs) if rng.random() < 0.6 else int(rng.integers(0, 37))
            before = (info["x"], info["y"])
            obs, reward, terminated, truncated, info = env.step(a)
            ev = env._ev
            expected = step_reward(cfg, before, (info["x"], info["y"]), ev[lay.EV_REWARD],
                                   info["success"], info["blown_up"])
            # the same formula; LLVM may fuse a multiply-add, so the last bits may differ
            assert reward == pytest.approx(expected, rel=1e-13, abs=1e-15), (case, episode)
            steps += 1
            successes += info["success"]
            if terminated or truncated:
                break
    assert successes > 5 and steps > 150  # both kinds of step were compared


@pytest.mark.parametrize("reward", ["furthest_x", "sparse", "progress"])
def test_a_blown_up_step_pays_as_the_reference_says(reward):
    cfg = load_experiment("fast-progress", [f"learning.reward={reward}"])
    p = kernels.pack(cfg)
    ev = np.zeros(lay.N_EV)
    ev[lay.EV_STATUS], ev[lay.EV_REWARD], ev[lay.EV_X], ev[lay.EV_Y] = lay.BLOWN_UP, 0.7, 0, 0
    got = kernels.env_reward(p, 0.4, 0.2, ev, cfg.learning.success_bonus, True)
    assert got == pytest.approx(step_reward(cfg, (0.4, 0.2), (0.0, 0.0), 0.7, False, True),
                                rel=1e-13)
    forever = -REWARD_STEP_COST / (1 - cfg.learning.gamma)  # the step cost for ever
    if reward == "sparse":
        assert got == pytest.approx(forever)
    elif reward == "progress":  # and the shaping to a terminal state: -Phi(0.4, 0.2)
        assert got == pytest.approx(forever + math.hypot(0.4 - cfg.wall.x2, 0.2))


def test_the_potential_is_minus_the_distance_to_the_recess_floor_centre():
    cfg = load_experiment("fast-progress")
    assert potential(cfg, cfg.wall.x2, 0.0) == 0.0
    assert potential(cfg, 0.35, 0.4) == pytest.approx(-0.5)
    assert potential(load_experiment("fast"), 0.35, 0.4) == 0.0  # furthest_x: none
    tilted = load_experiment("fast-progress", ["perturbation.wall_tilt=30"])
    # turned about (x1, 0): the floor's centre is x1 + (x2 - x1) (cos 30 deg, sin 30 deg)
    d, t = tilted.wall.x2 - tilted.wall.x1, math.radians(30)
    assert potential(tilted, tilted.wall.x1 + d * math.cos(t), d * math.sin(t)) == \
        pytest.approx(0.0, abs=1e-12)
    assert potential(tilted, tilted.wall.x2, 0.0) < -0.01


@pytest.mark.parametrize("reward", ["sparse", "progress"])
def test_the_vector_env_pays_what_single_envs_pay(reward):
    n = 8
    kw = {"experiment": "fast-progress", "max_episode_steps": 6,
          "overrides": [f"learning.reward={reward}", "perturbation.wall_tilt=4"]}
    vec = gym.make_vec(ENV_ID, num_envs=n, vectorization_mode="vector_entry_point", **kw)
    assert isinstance(vec, WallPushVectorEnv)
    sync = gym.make_vec(ENV_ID, num_envs=n, vectorization_mode="sync", **kw)
    vec.reset(seed=5)
    sync.reset(seed=5)
    rng = np.random.default_rng(2)
    successes = 0
    for _ in range(30):
        a = np.where(rng.random(n) < 0.7, 18, rng.integers(0, 37, n))
        out1, out2 = vec.step(a), sync.step(a)
        for k in range(4):
            np.testing.assert_array_equal(out1[k], out2[k])
        successes += out1[4]["success"].sum()
    assert successes > 0


def discounted(rewards, gamma):
    return sum(r * gamma**t for t, r in enumerate(rewards))


def episode_rewards(env, start_q, policy, steps):
    obs, _ = env.reset(options={"q": start_q})
    out, success = [], False
    for _ in range(steps):
        obs, r, terminated, truncated, info = env.step(policy(obs))
        out.append(r)
        success |= info["success"]
        if terminated or truncated:
            break
    return out, success


@pytest.mark.parametrize("gamma", [0.3, 0.9, 0.99])
@pytest.mark.parametrize("reward", ["sparse", "progress"])
def test_finishing_beats_never_finishing(reward, gamma):
    """From starts where aiming at the recess succeeds and pushing along +x leans on stage 1
    for ever (1,500 steps: gamma^1500 < 3e-7), success is worth more."""
    env = WallPushEnv(experiment="fast-progress", observation="continuous",
                      overrides=[f"learning.reward={reward}", f"learning.gamma={gamma}"],
                      max_episode_steps=1500)
    for start_q in [(0.3, 1.2), (0.0, 1.5), (0.7, 1.4)]:
        finish, succeeded = episode_rewards(env, start_q, aim, 12)
        never, ever = episode_rewards(env, start_q, lambda obs: 18, 1500)
        assert succeeded and not ever and len(never) == 1500, start_q
        assert discounted(finish, gamma) > discounted(never, gamma), (start_q, gamma)


def test_the_thesis_reward_pays_never_finishing_more_at_gamma_099():
    """The trap of ``furthest_x`` for long-horizon agents: leaning on stage 1 for ever earns
    about 0.6 / (1 - gamma) = 60 m, success with `fast`'s bonus of 20 about 21."""
    env = WallPushEnv(experiment="fast", observation="continuous", max_episode_steps=1500)
    finish, succeeded = episode_rewards(env, (0.3, 1.2), aim, 12)
    never, ever = episode_rewards(env, (0.3, 1.2), lambda obs: 18, 1500)
    assert succeeded and not ever
    assert discounted(never, 0.99) > 2 * discounted(finish, 0.99)
    assert discounted(never, 0.9) < discounted(finish, 0.9)  # the tabular learner's gamma


def test_the_env_default_is_the_progress_reward_at_gamma_099():
    env = gym.make(ENV_ID)
    cfg = env.unwrapped.cfg
    assert (cfg.name, cfg.learning.reward, cfg.learning.gamma) == ("fast-progress",
                                                                  "progress", 0.99)
    _, info = env.reset(seed=0)
    *_, info = env.step(0)
    assert "success" in info


def test_the_table_refuses_other_rewards_and_sb3_needs_the_same_gamma(tmp_path):
    res = invoke("train", "fast-progress", "-n", 2, "--runs-dir", tmp_path)
    assert res.exit_code == 2 and len(res.stderr.strip().splitlines()) == 1
    assert "learning.reward = 'progress'" in res.stderr and "SB3" in res.stderr
    res = invoke("validate", "fast", "learning.reward=progress", "learning.algorithm=ppo",
                 "sb3.gamma=0.99")
    assert res.exit_code == 2 and "must be learning.gamma = 0.9" in res.stderr


def test_the_cli_sb3_learner_trains_on_the_experiments_reward(tmp_path):
    """With sparse every step pays -0.1 besides the bonus, so every episode's reward row (the
    mean step reward without the bonus) is -0.1; furthest_x's are the tool's x [m]."""
    pytest.importorskip("stable_baselines3")
    cost = pytest.approx(-REWARD_STEP_COST)
    for reward, check in (("sparse", lambda rows: all(r == cost for r in rows)),
                          ("furthest_x", lambda rows: all(r != cost for r in rows))):
        runs = tmp_path / reward
        res = invoke("train", "fast", "learning.algorithm=ppo", f"learning.reward={reward}",
                     "sb3.n_envs=4", "sb3.n_steps=8", "sb3.batch_size=16", "sb3.n_epochs=2",
                     "-n", 20, "--eval-every", -1, "--runs-dir", runs)
        assert res.exit_code == 0, res.output
        (rows_file,) = runs.rglob("episodes.csv")
        with rows_file.open() as f:
            rewards = [float(row["mean_reward"]) for row in csv.DictReader(f)]
        assert len(rewards) >= 20 and check(rewards), (reward, rewards[:5])


@pytest.mark.slow
def test_ppo_learns_the_default_env_beyond_any_constant_direction():
    """A short PPO run (SB3's defaults but 512-step rollouts, 10,240 steps, seed 0) on the
    default env beats every constant force direction and the random policy on the same 100
    evaluation starts; the best constant direction (+x) reaches about 65 %."""
    pytest.importorskip("stable_baselines3")
    import torch
    from stable_baselines3 import PPO

    torch.set_num_threads(1)
    env = gym.make(ENV_ID)
    cfg = env.unwrapped.cfg
    best_constant = max(evaluate_policy(cfg, lambda obs, a=a: a, n_starts=100).success_rate
                        for a in range(cfg.control.n_actions))
    model = PPO("MlpPolicy", env, n_steps=512, seed=0).learn(10_240)
    learned = evaluate_policy(cfg, model, n_starts=100).success_rate
    assert best_constant < 0.75 and learned >= best_constant + 0.15, (learned, best_constant)
