"""Issue 5's methods: tool-position bins, success bonus, replay sweeps, and what they buy."""

import numpy as np
import pytest

from forcerl_cli import load_experiment
from forcerl_cli.config import preset_path
from forcerl_cli.errors import CheckpointError
from forcerl_cli.evaluation.protocol import evaluate, parse_policy
from forcerl_cli.learners.qtable import load_checkpoint, save_checkpoint
from forcerl_cli.rl.learning import AgentState, replay_sweeps, train
from forcerl_cli.rl.task import state_index
from forcerl_cli.sim import layouts as lay
from forcerl_cli.sim.model import inverse_kinematics

FAST = preset_path("fast")


def test_tool_grid_covers_the_workspace_with_a_per_seed_offset():
    a, b = load_experiment(FAST), load_experiment(FAST, ["seed=1"])
    assert a.tool_grid_origin != b.tool_grid_origin
    assert a.tool_grid_origin == load_experiment(FAST).tool_grid_origin  # seed decides it
    n, w = a.position_bins, a.learning.tool_bin_width
    for x0 in a.tool_grid_origin:
        assert x0 <= -a.arm.reach and x0 + n * w >= a.arm.reach
    assert a.table_shape == (n, n, 37)
    # the same tool cell for two arm poses at the same tool point, different cells apart
    p = np.array([0.5, 0.0])
    q = inverse_kinematics(a.arm, p)
    s = state_index(a, q, np.zeros(2))
    assert s == state_index(a, inverse_kinematics(a.arm, p + 1e-6), np.zeros(2))
    assert s != state_index(a, inverse_kinematics(a.arm, p - [0.2, 0.0]), np.zeros(2))


def test_replay_sets_q_to_the_mean_of_its_targets():
    cfg = load_experiment({}, ["learning.replay_sweeps=1", "learning.gamma=0.5",
                               "learning.terminal=absorb"])
    agent = AgentState.new(cfg)
    agent.Q[9, :] = 0.0
    agent.Q[9, 2] = 4.0  # V(9) = 4
    agent.transitions = np.array([
        [3, 1, 1.0, 9, 0],   # target 1 + 0.5 * 4 = 3
        [3, 1, 2.0, 9, 0],   # target 2 + 0.5 * 4 = 4
        [5, 0, 1.0, 9, 1],   # absorb: 1 / (1 - 0.5) = 2
    ], dtype=float)
    replay_sweeps(cfg, agent)
    assert agent.Q[3, 1] == pytest.approx(3.5) and agent.Q[5, 0] == pytest.approx(2.0)
    assert agent.guide[3] == 1 and agent.guide[5] == 0
    assert agent.Q[9, 2] == 4.0  # never a transition's start: unchanged


def test_success_bonus_is_paid_only_on_success_steps():
    cfg = load_experiment({}, ["learning.success_bonus=20", "learning.epsilon=0",
                               "learning.terminal=terminal", "learning.alpha=1"])
    agent = AgentState.new(cfg)
    agent.guide[:] = 18  # always +x
    chunks = list(train(cfg, agent, 10))
    log = np.concatenate([c.step_log for c in chunks])
    ok = log[:, lay.L_SUCCESS] != 0
    assert ok.any()
    q, r = log[:, lay.L_QVALUE], log[:, lay.L_REWARD]
    np.testing.assert_allclose(q[ok], r[ok] + 20)  # Q = r + bonus (alpha 1)
    assert np.all(q[~ok] < 20)


@pytest.mark.slow
def test_fast_preset_learns_the_task_in_1000_episodes():
    """Learning outcome: one seed of fast.yaml reaches the recess steadily from most starts."""
    cfg = load_experiment(FAST)
    agent = AgentState.new(cfg)
    for _ in train(cfg, agent, cfg.episodes.count):
        pass
    result = evaluate(cfg, parse_policy("greedy", 37), guide=agent.guide, n_starts=100)
    assert result.success_rate >= 0.85, result.summary()


@pytest.mark.slow
def test_resume_with_replay_continues_exactly(tmp_path):
    cfg = load_experiment(FAST, ["episodes.count=60", "learning.replay_sweeps=5"])
    whole = AgentState.new(cfg)
    for _ in train(cfg, whole, 60):
        pass
    part = AgentState.new(cfg)
    for _ in train(cfg, part, 25):
        pass
    save_checkpoint(tmp_path, cfg, part)
    part = load_checkpoint(tmp_path / "qtable.npz", cfg)
    for _ in train(cfg, part, 35):
        pass
    for k in ("Q", "visits", "guide", "transitions"):
        assert getattr(part, k).tobytes() == getattr(whole, k).tobytes(), k


def test_checkpoint_refuses_another_seeds_tool_grid(tmp_path):
    cfg = load_experiment(FAST)
    save_checkpoint(tmp_path, cfg, AgentState.new(cfg))
    with pytest.raises(CheckpointError, match="tool grid origin"):
        load_checkpoint(tmp_path / "qtable.npz", load_experiment(FAST, ["seed=5"]))
