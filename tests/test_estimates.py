"""Memory estimates: a DQN's replay buffer."""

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
    assert not list(tmp_path.rglob("sb3_checkpoint.npz")) and not list(tmp_path.rglob("run.json"))


# -- sweeps and studies estimate every trial and cell, disk included -------------
def test_a_space_that_can_exceed_the_limit_is_refused_up_front(tmp_path):
    (tmp_path / "space.yaml").write_text("learning.velocity_bins: {low: 2, high: 5000}\n")
    res = cli("sweep", "recommended", "--space", "space.yaml", "--trials", 1, "--seeds", 0,
              "--study-name", "big", cwd=tmp_path)
    line = one_error_line(res)
    assert "the sweep's space (at learning.velocity_bins=5000)" in line
    assert "lower learning.velocity_bins" in line
    assert not list(tmp_path.rglob("trials")) and not list(tmp_path.rglob("*.npz"))


@pytest.mark.parametrize("storage", [False, True])
def test_a_study_cell_over_the_limit_is_refused_before_it_trains(tmp_path, storage):
    extra = ["--storage", f"sqlite:///{tmp_path / 'c.db'}", "--study-name", "q"] \
        if storage else []
    res = cli("study", "thesis:learning.velocity_bins=5000", "--seeds", "0-1", "--episodes",
              5, "--starts", 4, *extra, cwd=tmp_path)
    line = one_error_line(res)
    assert "training thesis needs about" in line and "lower learning.velocity_bins" in line
    assert not list(tmp_path.rglob("*.npz")) and not list(tmp_path.rglob("episodes.csv"))


def test_checkpoints_that_cannot_fit_on_the_disk_are_refused(tmp_path, monkeypatch):
    import shutil

    cfg = load_experiment("thesis")
    resources.check_runs(cfg, 10, 3, tmp_path, "training thesis")  # fits
    usage = shutil.disk_usage(tmp_path)
    monkeypatch.setattr(shutil, "disk_usage",
                        lambda p: usage._replace(free=resources.checkpoint_bytes(cfg) * 2))
    with pytest.raises(resources.ResourceError, match="of disk for its checkpoints"):
        resources.check_runs(cfg, 10, 3, tmp_path, "training thesis")
