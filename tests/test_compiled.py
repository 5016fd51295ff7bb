"""``sim.compiled``: the compiled arm's named face gives the kernels' results, by name."""

import numpy as np
import pytest

from forcerl_cli import load_experiment
from forcerl_cli.sim import kernels
from forcerl_cli.sim import layouts as lay
from forcerl_cli.sim.compiled import CompiledArm, evaluation_starts, start_rng, start_state


@pytest.fixture(scope="module")
def cfg():
    return load_experiment({})


def test_rollout_is_the_kernels_by_name(cfg):
    """Keyword arguments in, the kernel's summary and record out, unchanged."""
    p = kernels.pack(cfg)
    st = start_state((1.0, 1.0))
    rec = lay.RECORD.zeros(6000)
    raw = kernels.rollout(p, st, 6000, lay.POLICY_CONSTANT, np.zeros(1, np.int64), 18,
                          np.zeros(1, np.int64), False, np.random.default_rng(0), rec, True,
                          False)
    ro = CompiledArm(cfg).rollout((1.0, 1.0), 6000, policy=lay.POLICY_CONSTANT, action=18,
                                  rng=np.random.default_rng(0), record=True)
    assert tuple(ro.summary) == raw
    assert ro.summary.status == lay.OK and ro.summary.success > 0
    np.testing.assert_array_equal(np.asarray(ro.record), rec)
    np.testing.assert_array_equal(ro.state, st)
    assert ro.record["hold"][ro.summary.success] == cfg.simulation.hold_substeps + 1


def test_unrecorded_and_stopped_rollouts(cfg):
    arm = CompiledArm(cfg)
    full = arm.rollout((1.0, 1.0), 6000, policy=lay.POLICY_CONSTANT, action=18,
                       rng=np.random.default_rng(0))
    assert full.record is None
    cut = arm.rollout((1.0, 1.0), 6000, policy=lay.POLICY_CONSTANT, action=18,
                      rng=np.random.default_rng(0), record=True, stop_at_success=True)
    assert cut.summary.substeps == full.summary.success + 1 == len(cut.record)
    assert cut.summary.success == full.summary.success


def test_replay_rebuilds_a_recorded_episode(cfg):
    """The greedy policy's actions, one per step, replayed from the same start: the same
    record, bit for bit (physics is deterministic)."""
    arm = CompiledArm(cfg)
    rng = np.random.default_rng(3)
    guide = rng.integers(0, cfg.control.n_actions, cfg.n_states)
    ro = arm.rollout((1.0, 1.0), 3000, policy=lay.POLICY_GUIDE, guide=guide, rng=rng,
                     record=True)
    nsub = cfg.simulation.substeps_per_step
    actions = ro.record["action"][::nsub].astype(np.int64)
    again = arm.replay(start_state((1.0, 1.0)), actions)
    np.testing.assert_array_equal(np.asarray(again.record), np.asarray(ro.record))
    np.testing.assert_array_equal(again.state, ro.state)


def test_greedy_success_agrees_with_the_rollout(cfg):
    arm = CompiledArm(cfg)
    guide = np.full(cfg.n_states, 18, np.int64)  # always +x
    n = round(cfg.evaluation.duration / cfg.simulation.dt)
    for i, q in enumerate(evaluation_starts(cfg, 8)):
        ro = arm.rollout(q, n, policy=lay.POLICY_GUIDE, guide=guide, rng=start_rng(cfg, i),
                         stop_at_success=True)
        assert arm.greedy_success(q, guide, n, start_rng(cfg, i)) == (ro.summary.success >= 0)


def test_regulate_is_the_kernels_by_name(cfg):
    from forcerl_cli.evaluation.handover import regulator_gains

    arm = CompiledArm(cfg)
    cut = arm.rollout((1.0, 1.0), 6000, policy=lay.POLICY_CONSTANT, action=18,
                      rng=np.random.default_rng(0), record=True, stop_at_success=True)
    k, f0 = cut.summary.substeps, float(cut.record["fx"][-1])
    st = cut.state.copy()
    rows = lay.RECORD.zeros(800)
    status, n = kernels.regulate(arm.p, st, 800, k, 5.0, regulator_gains(cfg), f0, rows, True)
    got = arm.regulate(cut.state.copy(), 800, first_substep=k, f_ref=5.0,
                       gains=regulator_gains(cfg), f_measured=f0)
    assert got.status == status and len(got.record) == n
    np.testing.assert_array_equal(np.asarray(got.record), rows[:n])
    assert got.record["t"][0] == pytest.approx(k * cfg.simulation.dt)


def test_sample_starts_are_the_kernels_draws(cfg):
    p = kernels.pack(cfg)
    rng = np.random.Generator(np.random.PCG64(cfg.evaluation.seed))
    st = np.zeros(lay.N_STATE)
    expected = []
    for _ in range(5):
        kernels.sample_start(p, rng, st)
        expected.append((st[lay.S_Q1], st[lay.S_Q2]))
    np.testing.assert_array_equal(evaluation_starts(cfg, 5), np.array(expected))


def test_rows_read_columns_by_name_without_copying():
    arr = lay.RECORD.zeros(4)
    rows = lay.RECORD.rows(arr)
    rows["fx"][:] = [1.0, 2.0, 3.0, 4.0]
    assert arr[:, lay.R_FX].tolist() == [1.0, 2.0, 3.0, 4.0]
    assert rows[1, lay.R_FX] == 2.0 and rows.shape == (4, lay.N_REC) and len(rows) == 4
    assert rows.head(2)["fx"].tolist() == [1.0, 2.0]
    both = rows.then(lay.RECORD.zeros(2))
    assert len(both) == 6 and both["fx"][-1] == 0.0
    assert rows.columns()["action"].dtype == np.int64
    with pytest.raises(ValueError):
        rows["no_such_column"]
