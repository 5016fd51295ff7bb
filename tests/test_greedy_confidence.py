"""``learning.greedy_confidence``: the guide table (the greedy policy that is tested and
saved) maximises Q(s, a) - c / sqrt(n(s, a)), so of two actions about as good the one sampled
more often is greedy, and a clearly better action still wins; training itself is unchanged."""

from pathlib import Path

import numpy as np
import pytest

from forcerl_cli import load_experiment
from forcerl_cli.rl.learning import AgentState, q_update, reference_train, train

FAST_300 = Path(__file__).parent.parent / "experiments" / "fast-300.yaml"


def test_a_near_tie_goes_to_the_well_sampled_action_a_clear_win_does_not():
    cfg = load_experiment({}, ["learning.greedy_confidence=3", "learning.learning_rate=mean",
                               "learning.gamma=0.5"])
    agent = AgentState.new(cfg)
    for _ in range(16):
        q_update(cfg, agent, 4, 7, 10.0, 9, False)  # Q(4, 7) = 10 from 16 samples: 10 - 0.75
    q_update(cfg, agent, 4, 2, 11.0, 9, False)  # Q(4, 2) = 11 from one sample: 11 - 3
    assert agent.Q[4, 2] > agent.Q[4, 7]
    assert agent.guide[4] == 7
    q_update(cfg, agent, 4, 5, 14.0, 9, False)  # one sample, but better by more than c
    assert agent.guide[4] == 5
    plain = load_experiment({}, ["learning.learning_rate=mean", "learning.gamma=0.5"])
    assert plain.learning.greedy_confidence == 0.0
    agent = AgentState.new(plain)
    for _ in range(16):
        q_update(plain, agent, 4, 7, 10.0, 9, False)
    q_update(plain, agent, 4, 2, 11.0, 9, False)
    assert agent.guide[4] == 2  # the default: the largest Q, however thinly sampled


@pytest.mark.parametrize("replay", [0, 3])
def test_training_is_unchanged_only_the_tested_table_differs(replay):
    overrides = ["seed=2", "episodes.steps=8", f"learning.replay_sweeps={replay}"]
    plain_cfg = load_experiment(FAST_300, overrides)
    cfg = load_experiment(FAST_300, [*overrides, "learning.greedy_confidence=10"])
    plain, agent, ref = AgentState.new(plain_cfg), AgentState.new(cfg), AgentState.new(cfg)
    for _ in train(cfg, agent, 12):
        pass
    reference_train(cfg, ref, 12)  # the compiled loop and its reference agree
    np.testing.assert_allclose(agent.Q, ref.Q, rtol=1e-9, atol=1e-12)
    assert (agent.guide == ref.guide).all() and (agent.visits == ref.visits).all()
    assert agent.rng.bit_generator.state == ref.rng.bit_generator.state
    for _ in train(cfg, agent, 28):
        pass
    for _ in train(plain_cfg, plain, 40):
        pass
    # explored and learned as without the term
    assert (agent.Q == plain.Q).all() and (agent.visits == plain.visits).all()
    assert agent.rng.bit_generator.state == plain.rng.bit_generator.state
    visited = agent.visits.sum(axis=1) > 0
    lcb = agent.Q - 10 / np.sqrt(np.maximum(1, agent.visits))
    assert (agent.guide[visited] == lcb[visited].argmax(axis=1)).all()
    assert (agent.guide[~visited] == plain.guide[~visited]).all()
    assert (agent.guide != plain.guide).any()  # and it changed some greedy action
