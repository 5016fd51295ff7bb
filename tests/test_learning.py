"""The update rule per terminal mode on a toy problem, schedules, determinism."""

import numpy as np
import pytest

from forcerl_cli import load_experiment
from forcerl_cli.rl.learning import AgentState, q_update, train
from forcerl_cli.sim import kernels


def toy(terminal, learning_rate="constant"):
    cfg = load_experiment({}, [f"learning.terminal={terminal}", "learning.alpha=0.5",
                               "learning.gamma=0.9", f"learning.learning_rate={learning_rate}"])
    agent = AgentState.new(cfg)
    agent.Q[:] = 0.0
    agent.Q[7] = 0.0
    agent.Q[7, 3] = 2.0  # max_a' Q(s'=7, a') = 2
    return cfg, agent


@pytest.mark.parametrize("terminal,success,expected,done", [
    ("skip", False, 0.5 * (1.0 + 0.9 * 2.0), False),
    ("skip", True, 0.0, True),                      # never updated (the listing)
    ("terminal", True, 0.5 * 1.0, True),            # target r
    ("absorb", True, 0.5 * 1.0 / (1 - 0.9), True),  # target r / (1 - gamma)
    ("continue", True, 0.5 * (1.0 + 0.9 * 2.0), False),
])
def test_update_per_terminal_mode(terminal, success, expected, done):
    for use_kernel in (False, True):
        cfg, agent = toy(terminal)
        if use_kernel:
            updated, is_done = kernels.q_update(kernels.pack(cfg), agent.Q, agent.visits,
                                                agent.guide, 0, 1, 1.0, 7, success)
        else:
            updated, is_done = q_update(cfg, agent, 0, 1, 1.0, 7, success)
        assert agent.Q[0, 1] == pytest.approx(expected)
        assert is_done == done and updated == (expected != 0.0)
        assert agent.visits[0, 1] == int(updated)
        if updated:
            assert agent.guide[0] == 1  # argmax of row 0 is now action 1


def test_count_based_alpha_starts_at_one():
    cfg, agent = toy("skip", "count")
    q_update(cfg, agent, 0, 1, 1.0, 7, False)
    assert agent.Q[0, 1] == pytest.approx(1.0 + 0.9 * 2.0)  # alpha = 1/1
    q_update(cfg, agent, 0, 1, 0.0, 7, False)
    assert agent.Q[0, 1] == pytest.approx(0.5 * 2.8 + 0.5 * 1.8)  # alpha = max(0.5, 1/2)


def test_guide_ties_take_first_index_and_unvisited_states_act_randomly():
    cfg = load_experiment({})
    agent = AgentState.new(cfg)
    assert len(set(agent.guide.tolist())) > 30  # random initial guide, not all action 0
    q_update(cfg, agent, 4, 9, 0.0, 4, False)  # Q row stays all zero: tie
    assert agent.guide[4] == 0


def test_epsilon_decays_linearly_to_floor():
    lr = load_experiment({}, ["learning.epsilon_decay=0.01", "learning.epsilon_min=0.1"]).learning
    assert [lr.epsilon_at(e) for e in (0, 10, 200)] == pytest.approx([0.9, 0.8, 0.1])
    cfg = load_experiment({}, ["learning.epsilon_decay=0.01", "learning.epsilon_min=0.1"])
    chunks = list(train(cfg, AgentState.new(cfg), 30))
    eps = np.concatenate([c.episodes["epsilon"] for c in chunks])
    np.testing.assert_allclose(eps, [max(0.1, 0.9 - 0.01 * e) for e in range(30)])


def run(cfg, n):
    agent = AgentState.new(cfg)
    for _ in train(cfg, agent, n):
        pass
    return agent


def test_same_seed_same_table_other_seed_differs():
    cfg = load_experiment({})
    a, b = run(cfg, 50), run(cfg, 50)
    np.testing.assert_array_equal(a.Q, b.Q)
    np.testing.assert_array_equal(a.guide, b.guide)
    c = run(load_experiment({}, ["seed=1"]), 50)
    assert not np.array_equal(a.Q, c.Q)


def test_early_end_on_success_and_step_counts():
    cfg = load_experiment({}, ["learning.epsilon=0.0", "learning.terminal=absorb"])
    agent = AgentState.new(cfg)
    agent.guide[:] = 18  # always +x: succeeds from most starts
    chunks = list(train(cfg, agent, 20))
    steps = np.concatenate([c.episodes["steps"] for c in chunks])
    success = np.concatenate([c.episodes["success"] for c in chunks])
    assert success.sum() > 0 and np.all(steps[success == 1] < 30)
    assert sum(len(c.step_log) for c in chunks) == steps.sum()


def test_four_d_table_trains():
    cfg = load_experiment({}, ["learning.velocity_bins=25"])
    assert cfg.table_shape == (25, 25, 25, 25, 37)
    agent = run(cfg, 3)
    assert agent.Q.shape == (25**4, 37) and agent.visits.sum() > 0
