"""``learning.greedy_confidence``: the guide table (the greedy policy that is tested and
saved) maximises Q(s, a) - c / sqrt(n(s, a)), so of two actions about as good the one sampled
more often is greedy, and a clearly better action still wins; training itself is unchanged."""

from pathlib import Path

import numpy as np
import pytest

from forcerl_cli import load_experiment
from forcerl_cli.errors import ConfigError
from forcerl_cli.rl.learning import AgentState, q_update, reference_train, train

FAST_300 = Path(__file__).parent.parent / "experiments" / "fast-300.yaml"


def test_a_negative_confidence_is_refused_with_the_key_and_what_is_allowed():
    with pytest.raises(ConfigError, match=r"greedy_confidence.*-1.*>= 0"):
        load_experiment({}, ["learning.greedy_confidence=-1"])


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
def test_compiled_training_matches_the_reference(replay):
    overrides = ["seed=2", f"learning.replay_sweeps={replay}"]
    cfg = load_experiment(FAST_300, [*overrides, "learning.greedy_confidence=3"])
    ref, fast = AgentState.new(cfg), AgentState.new(cfg)
    reference_train(cfg, ref, 12)
    for _ in train(cfg, fast, 12):
        pass
    np.testing.assert_allclose(fast.Q, ref.Q, rtol=1e-9, atol=1e-12)
    np.testing.assert_array_equal(fast.visits, ref.visits)
    np.testing.assert_array_equal(fast.guide, ref.guide)
    assert fast.rng.bit_generator.state == ref.rng.bit_generator.state


def test_training_is_unchanged_only_the_tested_table_differs():
    overrides = ["seed=2", "learning.greedy_confidence=10"]
    plain_cfg, cfg = load_experiment(FAST_300, ["seed=2"]), load_experiment(FAST_300, overrides)
    plain, agent = AgentState.new(plain_cfg), AgentState.new(cfg)
    for _ in train(plain_cfg, plain, 40):
        pass
    for _ in train(cfg, agent, 40):
        pass
    np.testing.assert_array_equal(agent.Q, plain.Q)  # explored and learned the same
    np.testing.assert_array_equal(agent.visits, plain.visits)
    assert agent.rng.bit_generator.state == plain.rng.bit_generator.state
    visited = agent.visits.sum(axis=1) > 0
    lcb = agent.Q - 10 / np.sqrt(np.maximum(1, agent.visits))
    np.testing.assert_array_equal(agent.guide[visited], lcb[visited].argmax(axis=1))
    np.testing.assert_array_equal(agent.guide[~visited], plain.guide[~visited])
    assert (agent.guide != plain.guide).any()  # and it changed some greedy action
