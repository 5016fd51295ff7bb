"""The test simulation: outcomes, categories, the hand-over, and ``forcerl evaluate``."""

import json

import numpy as np
import pytest
from clirun import invoke

from forcerl_cli import load_experiment
from forcerl_cli.errors import EvaluationError
from forcerl_cli.evaluation.protocol import (
    evaluate,
    evaluation_starts,
    parse_policy,
    reference_regulate,
)
from forcerl_cli.sim import kernels
from forcerl_cli.sim import layouts as lay
from forcerl_cli.sim.simulation import ArmState


@pytest.fixture
def thesis_cfg():
    return load_experiment("experiments/thesis.yaml")


def one(cfg, policy, q, **kw):
    return evaluate(cfg, parse_policy(policy, cfg.control.n_actions), starts=np.array([q]),
                    trace="all", **kw)


def test_always_plus_x_from_thesis_start_succeeds(thesis_cfg):
    r = one(thesis_cfg, "constant:0", (1.0, 1.0))
    s = r.starts[0]
    assert s.outcome == "success"
    assert 0 < s.first_contact_s < s.success_s < 6.0 and s.recess_s < s.success_s
    assert s.peak_force_n > 10.0 and s.final_force_n == pytest.approx(10.0, rel=0.05)
    tr = r.traces[0]
    assert tr.record.shape == (6000, lay.N_REC)
    assert tr.events["success_s"] == s.success_s and tr.events["handover_s"] is None


@pytest.mark.slow
def test_failure_categories(thesis_cfg):
    # pushing -x from (1, 1) never touches a wall
    assert one(thesis_cfg, "constant:180", (1.0, 1.0)).starts[0].outcome == "no_contact"
    # +x from a start level with stage 1, far above the opening: pressed stage 1 only
    q_up = evaluation_starts(thesis_cfg, 50)
    outcomes = {evaluate(thesis_cfg, parse_policy("constant:0", 37),
                         starts=q_up).starts[i].outcome for i in range(50)}
    assert {"success", "stage1_only"} <= outcomes
    # in the recess but pushing along y (no side walls): entered without steady contact
    cfg = load_experiment("experiments/thesis.yaml")
    from forcerl_cli.sim.model import inverse_kinematics
    q = inverse_kinematics(cfg.arm, np.array([0.62, 0.0]))
    r = one(cfg, "constant:90", (q[0], q[1]), duration=1.0)
    assert r.starts[0].outcome == "recess_no_hold"


def test_same_starts_for_every_policy_and_deterministic(thesis_cfg):
    a = evaluation_starts(thesis_cfg, 20)
    b = evaluation_starts(thesis_cfg, 20)
    assert np.array_equal(a, b)
    r1 = evaluate(thesis_cfg, parse_policy("random", 37), n_starts=20)
    r2 = evaluate(thesis_cfg, parse_policy("random", 37), n_starts=20)
    assert [s.row() for s in r1.starts] == [s.row() for s in r2.starts]
    assert [s.q0 for s in r1.starts] == [tuple(q) for q in a]


def test_regulator_kernel_matches_reference(thesis_cfg):
    cfg = thesis_cfg
    r = one(cfg, "constant:0", (1.0, 1.0))
    k = round(r.starts[0].success_s / cfg.simulation.dt) + 1
    st = np.array([1.0, 1.0, 0, 0, 0, 0.0])
    rec = np.zeros((k, lay.N_REC))
    kernels.rollout(kernels.pack(cfg), st, k, lay.POLICY_CONSTANT, np.zeros(625, np.int64),
                    18, np.zeros(1, np.int64), False, np.random.default_rng(0), rec, True,
                    False)
    f0 = rec[-1, lay.R_FX]
    ref_state = ArmState(st[:2].copy(), st[2:4].copy(), bool(st[4]), int(st[5]))
    from forcerl_cli.evaluation.protocol import regulator_gains
    out = np.zeros((800, lay.N_REC))
    kernels.regulate(kernels.pack(cfg), st, 800, k, 5.0, regulator_gains(cfg), f0, out, True)
    ref = reference_regulate(cfg, ref_state, 800, 5.0, f0)
    np.testing.assert_allclose(out[:, [lay.R_FX, lay.R_FY, lay.R_FCX,
                                       lay.R_FCY]], ref, rtol=1e-9, atol=1e-9)


def test_hold_force_settles(thesis_cfg):
    r = one(thesis_cfg, "constant:0", (1.0, 1.0), hold_force=5.0)
    h = r.starts[0].handover
    assert h is not None and h.settling_s is not None and h.settling_s < 2.0
    assert abs(h.steady_state_error_n) < 0.05
    assert r.traces[0].events["handover_s"] == pytest.approx(r.starts[0].success_s + 0.001)
    assert r.starts[0].final_force_n == pytest.approx(5.0, abs=0.1)


def test_bad_requests(thesis_cfg):
    with pytest.raises(EvaluationError, match="needs a learned guide table"):
        evaluate(thesis_cfg, parse_policy("greedy", 37))
    with pytest.raises(EvaluationError, match="constant:ANGLE_DEG"):
        parse_policy("sideways", 37)
    with pytest.raises(EvaluationError, match="inside the wall"):
        one(thesis_cfg, "random", (0.0, 0.0))


def test_cli_evaluate_run_and_baselines(tiny, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    out = invoke("train", tiny, "--json", "--runs-dir", tmp_path / "runs")
    run = json.loads(out.stdout)["run_dir"]
    res = invoke("evaluate", run, "--starts", 30, "--baselines")
    assert res.exit_code == 0, res.output
    assert "greedy" in res.stdout and "constant:0" in res.stdout and "95% CI" in res.stdout
    summary = json.loads((tmp_path / run / "eval" / "greedy-starts30" / "summary.json").read_text())
    assert summary["n_starts"] == 30 and len(summary["baselines"]) == 2
    csv = (tmp_path / run / "eval" / "greedy-starts30" / "starts.csv").read_text().splitlines()
    assert len(csv) == 31 and csv[0].startswith("start,q1_rad")
    res = invoke("evaluate", run, "--start", "1,1", "--policy", "constant:0", "--json")
    obj = json.loads(res.stdout)
    assert obj["n_starts"] == 1 and obj["success_rate"] == 1.0
    assert obj["first_contact_s"] > 0 and obj["success_s"] > obj["recess_s"]
    res = invoke("evaluate", run, "--start", "1,1", "--policy", "constant:180", "--json")
    obj = json.loads(res.stdout)
    assert obj["first_contact_s"] is None and obj["success_s"] is None


def test_cli_evaluate_experiment_without_run(tmp_path):
    res = invoke("evaluate", "--experiment", "experiments/thesis.yaml", "--starts", 20,
                 "--json")
    assert res.exit_code == 0, res.output
    assert json.loads(res.stdout)["policy"] == "constant:0"
    res = invoke("evaluate", "--experiment", "experiments/thesis.yaml", "--policy", "greedy")
    assert res.exit_code == 2 and "guide table" in res.output
    res = invoke("evaluate", tmp_path)
    assert res.exit_code == 2 and "not a forcerl run folder" in res.output


@pytest.mark.slow
def test_seed_group_train_and_evaluate(tiny, tmp_path):
    res = invoke("train", tiny, "--seeds", "0-2", "--runs-dir", tmp_path / "runs", "--json")
    assert res.exit_code == 0, res.output
    obj = json.loads(res.stdout)
    assert [r["seed"] for r in obj["runs"]] == [0, 1, 2]
    group = obj["group"]
    res = invoke("evaluate", group, "--starts", 20, "--json")
    s = json.loads(res.stdout)
    assert [r["seed"] for r in s["seeds"]] == [0, 1, 2] and s["n_seeds"] == 3
    rates = [r["success_rate"] for r in s["seeds"]]
    assert s["mean_success_rate"] == pytest.approx(np.mean(rates))
    res = invoke("evaluate", group, "--starts", 20)
    assert "mean over 3 seeds" in res.stdout
    assert (tmp_path / "runs" / "tiny").exists()
