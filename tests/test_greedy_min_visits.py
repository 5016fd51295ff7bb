"""``learning.greedy_min_visits``: the guide action is the best of the actions sampled often
enough, so one lucky sample cannot make an action greedy."""

from pathlib import Path

import numpy as np
import pytest

from forcerl_cli import load_experiment
from forcerl_cli.config import preset_path
from forcerl_cli.errors import ConfigError
from forcerl_cli.rl.learning import AgentState, q_update, reference_train, replay_sweeps, train

FAST = preset_path("fast")
FAST_300 = Path(__file__).parent.parent / "experiments" / "fast-300.yaml"


@pytest.mark.parametrize("key", ["greedy_min_visits", "greedy_confidence"])
def test_a_negative_count_is_refused_with_the_key_and_what_is_allowed(key):
    with pytest.raises(ConfigError, match=rf"{key}.*-1.*>= 0"):
        load_experiment({}, [f"learning.{key}=-1"])


def test_one_lucky_sample_does_not_beat_a_well_sampled_action():
    cfg = load_experiment({}, ["learning.greedy_min_visits=2", "learning.learning_rate=mean",
                               "learning.terminal=absorb", "learning.gamma=0.5"])
    agent = AgentState.new(cfg)
    for _ in range(3):
        q_update(cfg, agent, 4, 7, 1.0, 9, False)  # Q(4, 7) = 1 from three samples
    assert agent.guide[4] == 7
    q_update(cfg, agent, 4, 2, 10.0, 9, True)  # one success sample: Q(4, 2) = 20
    assert agent.Q[4, 2] > agent.Q[4, 7]
    assert agent.guide[4] == 7
    q_update(cfg, agent, 4, 2, 10.0, 9, True)  # a second sample: now it counts
    assert agent.guide[4] == 2
    # a state where no action has enough samples: the best of all
    q_update(cfg, agent, 5, 3, 1.0, 9, False)
    assert agent.guide[5] == 3


def test_the_default_takes_the_best_of_all_actions():
    cfg = load_experiment({}, ["learning.learning_rate=mean"])
    assert cfg.learning.greedy_min_visits == 0
    agent = AgentState.new(cfg)
    for _ in range(3):
        q_update(cfg, agent, 4, 7, 1.0, 9, False)
    q_update(cfg, agent, 4, 2, 10.0, 9, False)
    assert agent.guide[4] == 2


def test_replay_refreshes_the_guide_by_the_same_rule():
    cfg = load_experiment({}, ["learning.replay_sweeps=1", "learning.gamma=0.5",
                               "learning.terminal=absorb", "learning.greedy_min_visits=2"])
    agent = AgentState.new(cfg)
    agent.transitions = np.array([[3, 1, 1.0, 9, 0], [3, 1, 1.0, 9, 0], [3, 4, 5.0, 9, 1]],
                                 dtype=float)
    agent.visits[3, 1], agent.visits[3, 4] = 2, 1
    replay_sweeps(cfg, agent)
    assert agent.Q[3, 4] > agent.Q[3, 1]
    assert agent.guide[3] == 1


@pytest.mark.parametrize("overrides", [
    ["learning.greedy_min_visits=2", "episodes.steps=8"],
    ["learning.greedy_min_visits=2", "learning.replay_sweeps=3", "episodes.steps=8"],
])
def test_compiled_training_matches_the_reference(overrides):
    cfg = load_experiment(FAST, overrides)
    ref, fast = AgentState.new(cfg), AgentState.new(cfg)
    reference_train(cfg, ref, 12)
    for _ in train(cfg, fast, 12):
        pass
    np.testing.assert_allclose(fast.Q, ref.Q, rtol=1e-9, atol=1e-12)
    np.testing.assert_array_equal(fast.visits, ref.visits)
    np.testing.assert_array_equal(fast.guide, ref.guide)
    assert fast.rng.bit_generator.state == ref.rng.bit_generator.state
    # the rule is in force: every guide action of a state with a well-sampled action is one
    m = cfg.learning.greedy_min_visits
    rich = (fast.visits >= m).any(axis=1)
    assert rich.any()
    assert (fast.visits[rich, fast.guide[rich]] >= m).all()
    assert (fast.guide != fast.Q.argmax(axis=1)).any()  # and it changed some greedy action


@pytest.mark.parametrize("replay", [0, 3])
def test_hold_start_credit_compiled_matches_the_reference(replay):
    # seed 2 of the 300-episode preset holds across a step boundary in its first 3 episodes
    overrides = ["seed=2", "learning.epsilon=0.3", f"learning.replay_sweeps={replay}"]
    cfg = load_experiment(FAST_300, [*overrides, "learning.success_credit=hold_start"])
    ref, fast = AgentState.new(cfg), AgentState.new(cfg)
    reference_train(cfg, ref, 3)
    for _ in train(cfg, fast, 3):
        pass
    step_cfg = load_experiment(FAST_300, [*overrides, "learning.success_credit=step"])
    step = AgentState.new(step_cfg)
    for _ in train(step_cfg, step, 3):
        pass
    assert not np.array_equal(step.Q, fast.Q)  # a carried hold was credited
    np.testing.assert_allclose(fast.Q, ref.Q, rtol=1e-9, atol=1e-12)
    np.testing.assert_array_equal(fast.visits, ref.visits)
    np.testing.assert_array_equal(fast.guide, ref.guide)
    np.testing.assert_allclose(fast.transitions, ref.transitions, rtol=1e-9, atol=1e-12)
    assert fast.rng.bit_generator.state == ref.rng.bit_generator.state


def test_hold_start_credit_needs_an_ending_success():
    with pytest.raises(ConfigError, match=r"success_credit.*terminal or absorb.*'skip'"):
        load_experiment({}, ["learning.success_credit=hold_start", "learning.terminal=skip"])
