"""``forcerl robustness`` and the perturbation keys on the command line."""

import json
from pathlib import Path

import pytest
from clirun import invoke

from forcerl_cli import load_experiment
from forcerl_cli.evaluation.robustness import (
    ALL,
    Suite,
    TableEvaluator,
    evaluate_suite,
    load_suite,
)
from forcerl_cli.rl.learning import AgentState, train


@pytest.fixture(autouse=True)
def in_tmp(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)



TINY = ["fast", "episodes.count=40", "evaluation.starts=8", "evaluation.duration=2",
        "--no-trace", "--quiet"]


@pytest.mark.parametrize("override, needle", [
    ("perturbation.wall_tilt=[10,-10]", "needs min <= max"),
    ("perturbation.angle_noise=-0.01", "must be >= 0"),
    ("perturbation.wall_tilt=40", "cuts into the start region"),
    ("perturbation.delay=2.5", "not a multiple of simulation.dt"),
])
def test_bad_perturbation_one_line_exit_2_nothing_written(tmp_path, override, needle):
    result = invoke("train", "fast", override)
    assert result.exit_code == 2 and "Traceback" not in result.output
    assert needle in result.stderr and len(result.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "runs").exists()


def test_validate_explain_documents_the_perturbation_section():
    out = invoke("validate", "--explain").stdout
    assert "perturbation:" in out and "wall_tilt: 0.0" in out and "range [min, max]" in out


def test_robustness_command_writes_table_summary_and_figure(tmp_path):
    result = invoke("train", *TINY, "--json")
    assert result.exit_code == 0, result.output
    run = Path(json.loads(result.stdout)["run_dir"])
    suite = tmp_path / "suite.yaml"
    suite.write_text("name: small\nfactors:\n  wall_tilt: [-5, 5]\n  delay: [0, 20]\n")
    result = invoke("robustness", run, "--suite", suite, "--json")
    assert result.exit_code == 0, result.output
    s = json.loads(result.stdout)
    rows = s["columns"][0]["conditions"]
    assert [(r["factor"], r["level"]) for r in rows] == [
        ("nominal", None), ("wall_tilt", -5.0), ("wall_tilt", 5.0), ("delay", 0.0),
        ("delay", 20.0), ("all", None)]
    for r in rows:
        assert r["starts"] == 8 and sum(r["outcomes"].values()) == 8
        assert r["ci95"][0] <= r["success_rate"] <= r["ci95"][1]
    folder = run / "robustness" / "small"
    assert {p.name for p in folder.iterdir()} == {"summary.json", "table.md",
                                                  "success_vs_level.png"}
    # delay 0 is the nominal task: the same outcomes, start for start
    assert rows[3]["outcomes"] == rows[0]["outcomes"]
    text = invoke("robustness", run, "--suite", suite).stdout
    assert "| wall_tilt = -5 |" in text and "| all |" in text


@pytest.mark.parametrize("text, needle", [
    ("factors:\n  wall_tlit: [1, 2]\n", "did you mean 'wall_tilt'"),
    ("factors:\n  delay: [0, 2.5]\n", "not a multiple of simulation.dt"),
    ("factors:\n  wall_tilt: [60]\n", "cuts into the start region"),
    ("factors: []\n", "a suite is a mapping"),
    ("factors:\n  angle_noise: [-1]\n", "must be >= 0"),
])
def test_bad_suite_one_line_exit_2_nothing_written(tmp_path, text, needle):
    result = invoke("train", *TINY, "--json")
    run = Path(json.loads(result.stdout)["run_dir"])
    suite = tmp_path / "bad.yaml"
    suite.write_text(text)
    result = invoke("robustness", run, "--suite", suite)
    assert result.exit_code == 2 and needle in result.stderr, result.output
    assert len(result.stderr.strip().splitlines()) == 1
    assert not (run / "robustness").exists()


def test_every_policy_sees_the_same_perturbed_starts():
    cfg = load_experiment("fast", ["episodes.count=30", "evaluation.starts=10",
                                   "evaluation.duration=1"])
    suite = Suite("s", {"angle_noise": (0.01,), "wall_tilt": (-8.0, 8.0)})
    agent = AgentState.new(cfg)
    list(train(cfg, agent, 30))
    a = evaluate_suite(cfg, TableEvaluator(agent.guide), suite)
    b = evaluate_suite(cfg, TableEvaluator(agent.guide.copy()), suite)
    assert [r.outcomes for r in a] == [r.outcomes for r in b]
    assert a[-1].factor == ALL


def test_default_suite_is_shipped_and_matches_the_experiments_copy():
    shipped = load_suite()
    assert set(shipped.factors) >= {"wall_x_offset", "wall_tilt", "angle_noise", "force_noise",
                                    "delay", "viscous_scale", "wall_stiffness_scale",
                                    "wall_friction"}
    root = Path(__file__).resolve().parents[1]
    assert load_suite(root / "experiments" / "suites" / "default.yaml") == shipped


def test_any_policy_through_the_env_matches_the_table_path():
    # always +x, once as a guide table and once as a plain callable through the env
    cfg = load_experiment("fast", ["evaluation.starts=6", "evaluation.duration=2"])
    suite = Suite("s", {"wall_x_offset": (-0.03,), "wall_stiffness_scale": (3.0,)})
    import numpy as np

    from forcerl_cli.evaluation.robustness import EnvEvaluator

    table = evaluate_suite(cfg, TableEvaluator(np.full(cfg.n_states, 18)), suite)
    env = evaluate_suite(cfg, EnvEvaluator(lambda obs: 18), suite)
    assert [r.outcomes for r in env] == [r.outcomes for r in table]


def test_robustness_of_an_sb3_run(tmp_path):
    pytest.importorskip("stable_baselines3")
    res = invoke("train", "fast", "learning.algorithm=dqn", "sb3.learning_starts=20",
                 "sb3.buffer_size=2000", "evaluation.starts=4", "evaluation.duration=1",
                 "-n", 20, "--eval-every", 0, "--json", "--runs-dir", tmp_path / "runs")
    assert res.exit_code == 0, res.output
    run = Path(json.loads(res.stdout)["run_dir"])
    suite = tmp_path / "suite.yaml"
    suite.write_text("factors:\n  wall_tilt: [-5]\n  delay: [10]\n")
    result = invoke("robustness", run, "--suite", suite, "--json")
    assert result.exit_code == 0, result.output
    rows = json.loads(result.stdout)["columns"][0]["conditions"]
    assert [r["factor"] for r in rows] == ["nominal", "wall_tilt", "delay", "all"]
    assert all(sum(r["outcomes"].values()) == 4 for r in rows)
