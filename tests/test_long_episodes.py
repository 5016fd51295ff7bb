"""Long episodes: a compiled call simulates a bounded number of substeps, so a signal
stops a run inside an episode of any length, with the same results as one call."""

import json
import signal
from pathlib import Path

import numpy as np
import pytest
from clirun import cli, spawn, wait_for

from forcerl_cli.config import load_experiment
from forcerl_cli.learners.qtable import load_run
from forcerl_cli.rl.learning import AgentState, train

FAST_300 = str(Path(__file__).parents[1] / "experiments" / "fast-300.yaml")


def _trained(cfg, n, **options):
    agent = AgentState.new(cfg)
    chunks = list(train(cfg, agent, n, **options))
    return agent, chunks


@pytest.mark.parametrize("name, overrides", [
    ("fast", []),
    ("fast", ["learning.replay_sweeps=2"]),  # the replay store and its sweeps
    ("thesis", []),
    ("robust", []),  # a perturbation draw per episode, sensing noise
    # a hold carried across a step boundary, credited to the step before (seed 2, episode 3)
    (FAST_300, ["seed=2", "learning.epsilon=0.3", "learning.replay_sweeps=3",
                "learning.success_credit=hold_start"]),
])
def test_an_episode_trained_in_parts_equals_the_episode_in_one_call(name, overrides):
    cfg = load_experiment(name, overrides)
    whole, whole_chunks = _trained(cfg, 5)
    parts, part_chunks = _trained(cfg, 5, call_substeps=2 * cfg.simulation.substeps_per_step)
    assert len(part_chunks) > len(whole_chunks)  # it did split the episodes
    for key in ("Q", "visits", "guide", "transitions"):
        assert np.array_equal(getattr(whole, key), getattr(parts, key)), key
    assert whole.rng.bit_generator.state == parts.rng.bit_generator.state
    assert (whole.substeps, whole.filtered, whole.filtered_heavy, whole.episodes_done) == \
        (parts.substeps, parts.filtered, parts.filtered_heavy, parts.episodes_done)
    for key in whole_chunks[0].episodes:
        assert np.array_equal(np.concatenate([c.episodes[key] for c in whole_chunks]),
                              np.concatenate([c.episodes[key] for c in part_chunks])), key
    assert np.array_equal(np.concatenate([c.step_log for c in whole_chunks]),
                          np.concatenate([c.step_log for c in part_chunks]))


def test_between_two_parts_the_agent_holds_the_state_before_the_episode():
    """What a run stopped inside an episode saves: the last whole episode, so that resuming
    repeats the episode with the same draws (resume == one longer run)."""
    cfg = load_experiment("fast")
    agent = AgentState.new(cfg)
    list(train(cfg, agent, 2))
    Q, rng_state = agent.Q.copy(), agent.rng.bit_generator.state
    parts = train(cfg, agent, 1, call_substeps=cfg.simulation.substeps_per_step)
    first = next(parts)
    assert len(first.episodes["episode"]) == 0 and agent.episodes_done == 2
    assert np.array_equal(agent.Q, Q) and agent.rng.bit_generator.state == rng_state
    parts.close()  # stopped here: nothing of the episode reached the agent
    assert np.array_equal(agent.Q, Q) and agent.rng.bit_generator.state == rng_state


@pytest.mark.slow
def test_ctrl_c_inside_a_long_episode_saves_a_checkpoint_resume_accepts(tmp_path):
    # three episodes of 10^8 substeps each (success does not end them): one call per
    # chunk of episodes would run for tens of seconds before it could see the signal
    proc = spawn("train", "fast", "episodes.steps=200000", "episodes.count=3",
                 "learning.terminal=continue", "--no-trace", "--quiet", cwd=tmp_path)
    wait_for(lambda: list(tmp_path.glob("runs/fast/[!.]*/run.json")), proc)
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=300)
    assert proc.returncode == 0, err
    assert "interrupted" in out and "forcerl resume" in out
    (run,) = tmp_path.glob("runs/fast/[!.]*")
    info = json.loads((run / "run.json").read_text())
    # stopped inside the first episode (one call per chunk of episodes would finish all 3)
    assert info["status"] == "interrupted" and info["episodes_done"] == 0
    assert load_run(run)[1].episodes_done == 0
    res = cli("resume", run, "-n", "1", "--no-trace", "--json", cwd=tmp_path, timeout=600)
    assert res.returncode == 0, res.stderr
    assert json.loads(res.stdout)["episodes_done"] == 1


def _arms(cfg, part_steps):
    """The compiled arm of ``cfg`` and a second one that splits at ``part_steps`` steps."""
    from forcerl_cli.sim.compiled import CompiledArm

    whole, parts = CompiledArm(cfg), CompiledArm(cfg)
    parts.call_substeps = part_steps * cfg.simulation.substeps_per_step
    calls = []
    inner = parts._rollout

    def counted(*args):
        calls.append(args[2])
        return inner(*args)

    parts._rollout = counted
    return whole, parts, calls


@pytest.mark.parametrize("name, overrides, splits", [
    ("fast", [], True),
    ("thesis", [], True),
    ("robust", [], True),
    ("thesis", ["perturbation.delay=20"], True),  # 20 ms: within one 100 ms step
    # the greedy action chosen every substep: the delay line holds several commands at a
    # step boundary, so that rollout runs in one call
    ("thesis", ["perturbation.delay=20", "evaluation.lookup=substep"], False),
])
def test_a_test_rollout_in_parts_equals_the_rollout_in_one_call(name, overrides, splits):
    from forcerl_cli.sim import layouts as lay
    from forcerl_cli.sim.compiled import evaluation_starts, start_rng

    cfg = load_experiment(name, overrides)
    whole, parts, calls = _arms(cfg, 3)
    n = round(cfg.evaluation.duration / cfg.simulation.dt)
    guide = np.random.default_rng(1).integers(0, cfg.control.n_actions, cfg.n_states)
    for i, q in enumerate(evaluation_starts(cfg, 6)):
        for policy, stop in ((lay.POLICY_GUIDE, True), (lay.POLICY_GUIDE, False),
                             (lay.POLICY_RANDOM, False), (lay.POLICY_CONSTANT, True)):
            a, b = (arm.rollout(q, n, policy=policy, rng=start_rng(cfg, i), guide=guide,
                                action=cfg.control.n_actions // 2, stop_at_success=stop,
                                lookup_every_substep=cfg.evaluation.lookup == "substep")
                    for arm in (whole, parts))
            assert a.summary == b.summary and np.array_equal(a.state, b.state)
        assert whole.greedy_success(q, guide, n, start_rng(cfg, i)) == \
            parts.greedy_success(q, guide, n, start_rng(cfg, i))
    assert min(calls) <= 3 * cfg.simulation.substeps_per_step < n  # it did split some
    assert (max(calls) == n) != splits  # and, with the greedy action per substep, not those
