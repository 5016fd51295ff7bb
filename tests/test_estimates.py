"""Memory estimates the issue found missing (issue 19): a DQN's replay buffer (case 15)."""

import gymnasium as gym
import pytest
from clirun import cli, one_error_line

from forcerl_cli.config import load_experiment
from forcerl_cli.io import resources


@pytest.mark.parametrize("observation", ["discrete", "continuous"])
def test_the_replay_buffer_estimate_is_what_sb3_allocates(observation):
    pytest.importorskip("stable_baselines3")
    from stable_baselines3.common.buffers import ReplayBuffer

    from forcerl_cli.envs.wallpush import observation_space

    cfg = load_experiment("fast", ["learning.algorithm=dqn", "sb3.buffer_size=1000",
                                   f"learning.observation={observation}"])
    buf = ReplayBuffer(1000, observation_space(cfg, observation),
                       gym.spaces.Discrete(cfg.control.n_actions), device="cpu")
    real = sum(getattr(buf, k).nbytes for k in ("observations", "next_observations",
                                                "actions", "rewards", "dones", "timeouts"))
    assert resources.replay_buffer_bytes(cfg) == real
    est = resources.training_estimate(cfg, cfg.episodes.count)
    assert est.parts["replay buffer"] == (2 * real, "sb3.buffer_size")
    assert resources.replay_buffer_bytes(load_experiment("fast")) == 0


def test_a_huge_dqn_buffer_is_refused_before_anything_is_written(tmp_path):
    pytest.importorskip("stable_baselines3")
    res = cli("train", "fast", "learning.algorithm=dqn", "learning.observation=continuous",
              "sb3.buffer_size=20000000", "episodes.count=5", "--memory-limit", "200M",
              cwd=tmp_path)
    line = one_error_line(res)
    assert "the replay buffer alone takes 4.6 GiB: lower sb3.buffer_size" in line
    assert not list(tmp_path.rglob("replay_buffer.pkl")) and not list(tmp_path.rglob("run.json"))
