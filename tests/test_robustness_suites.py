"""Robustness suites with fixed combinations, the worst seed per condition, and starts that
lie in front of the perturbed wall on every evaluation path."""

import json
import math
from pathlib import Path

import numpy as np
import pytest
from clirun import invoke

from forcerl_cli import load_experiment
from forcerl_cli.errors import ConfigError, EvaluationError
from forcerl_cli.evaluation.robustness import (
    Condition,
    EnvEvaluator,
    Suite,
    TableEvaluator,
    check_suite,
    condition_config,
    condition_starts,
    evaluate_suite,
    load_suite,
    perturbation_streams,
)
from forcerl_cli.evaluation.starts import check_start
from forcerl_cli.sim.contact import to_wall_frame, update_latch, wall_force
from forcerl_cli.sim.model import forward_kinematics
from forcerl_cli.sim.perturbation import effective_config, tilt_rad

TINY = ["fast", "episodes.count=40", "evaluation.starts=8", "evaluation.duration=2",
        "--no-trace", "--quiet"]
ROBUST = Path(__file__).resolve().parents[1] / "experiments" / "robust.yaml"
POSE, CONTACT = {"wall_x_offset", "wall_tilt"}, {"wall_stiffness_scale", "wall_friction",
                                                   "viscous_scale"}
SENSING = {"angle_noise", "force_noise", "delay"}


@pytest.fixture(autouse=True)
def in_tmp(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)


def _suite(tmp_path, text):
    path = tmp_path / "suite.yaml"
    path.write_text(text)
    return path


# -- the schema -------------------------------------------------------------------------------
def test_a_combination_is_one_condition_after_the_levels_and_before_all(tmp_path):
    s = load_suite(_suite(tmp_path, "name: c\nfactors:\n  wall_tilt: [-5, 5]\ncombinations:\n"
                          "  tilted-late: {wall_tilt: -5, delay: 10}\n"))
    assert s.combinations == {"tilted-late": {"wall_tilt": -5.0, "delay": 10.0}}
    assert [(c.kind, c.name, c.level) for c in s.conditions()] == [
        ("nominal", "nominal", None), ("factor", "wall_tilt", -5.0),
        ("factor", "wall_tilt", 5.0), ("combination", "tilted-late", None), ("all", "all", None)]


def test_a_suite_of_combinations_only_has_no_all_at_once(tmp_path):
    s = load_suite(_suite(tmp_path, "combinations:\n  a: {wall_tilt: 5, angle_noise: 0.01}\n"))
    assert [c.kind for c in s.conditions()] == ["nominal", "combination"]


@pytest.mark.parametrize("text, needle", [
    ("combinations:\n  a: {wall_tlit: 5, delay: 10}\n",
     "combinations.a: unknown factor 'wall_tlit'; did you mean 'wall_tilt'"),
    ("combinations:\n  a: {wall_tilt: 5}\n", "must map two or more factors"),
    ("combinations:\n  a: {wall_tilt: [1, 2], delay: 10}\n", "combinations.a.wall_tilt = [1, 2]"
     ": must be one number"),
    ("combinations:\n  all: {wall_tilt: 5, delay: 10}\n", "a combination's name must be"),
    ("combinations:\n  wall_tilt: {wall_tilt: 5, delay: 10}\n", "a combination's name must be"),
    ("combinations: [1]\n", "a suite is a mapping"),
    ("combinatoins:\n  a: {wall_tilt: 5, delay: 10}\nfactors:\n  delay: [0]\n",
     "did you mean 'combinations'"),
])
def test_a_bad_combination_is_one_line(tmp_path, text, needle):
    with pytest.raises(ConfigError) as exc:
        load_suite(_suite(tmp_path, text))
    assert len(exc.value.problems) == 1 and needle in exc.value.problems[0], exc.value.problems


@pytest.mark.parametrize("levels, needle", [
    ("{wall_tilt: 60, delay: 10}", "cuts into the start region"),
    ("{angle_noise: -0.01, delay: 10}", "must be >= 0"),
    ("{wall_tilt: 5, delay: 2.5}", "not a multiple of simulation.dt"),
])
def test_a_combination_level_outside_its_range_is_one_line_naming_it(tmp_path, levels, needle):
    suite = load_suite(_suite(tmp_path, f"name: c\ncombinations:\n  bad-one: {levels}\n"))
    with pytest.raises(ConfigError) as exc:
        check_suite(load_experiment("fast"), suite)
    [problem] = exc.value.problems
    assert problem.startswith("suite c: combination bad-one: ") and needle in problem


def test_every_problem_of_a_suite_is_reported_at_once_each_once(tmp_path):
    suite = load_suite(_suite(tmp_path, "name: c\nfactors:\n  delay: [0, 2.5]\ncombinations:\n"
                              "  x: {wall_tilt: 60, delay: 10}\n"))
    with pytest.raises(ConfigError) as exc:
        check_suite(load_experiment("fast"), suite)
    assert len(exc.value.problems) == 2  # the level and the combination; "all" says nothing new


def test_the_command_refuses_a_bad_combination_before_anything_is_evaluated(tmp_path):
    run = Path(json.loads(invoke("train", *TINY, "--json").stdout)["run_dir"])
    suite = _suite(tmp_path, "combinations:\n  x: {wall_tilt: 5, angle_noise: -1}\n")
    res = invoke("robustness", run, "--suite", suite)
    assert res.exit_code == 2 and "Traceback" not in res.output
    assert "combination x" in res.stderr and len(res.stderr.strip().splitlines()) == 1
    assert not (run / "robustness").exists()


def test_the_default_suite_mixes_pose_contact_and_sensing_inside_robust_yaml():
    suite, robust = load_suite(), load_experiment(ROBUST)
    assert len(suite.combinations) >= 5
    for name, levels in suite.combinations.items():
        assert set(levels) & POSE and set(levels) & CONTACT and set(levels) & SENSING, name
        for key, level in levels.items():
            factor = getattr(robust.perturbation, key)
            assert factor.lo <= level <= factor.hi, (name, key, level)
    check_suite(robust, suite)


# -- combinations are evaluated as one condition ------------------------------------------------
def test_a_combination_applies_every_one_of_its_levels():
    cfg = load_experiment("fast", ["evaluation.starts=5"])
    combo = Condition("combination", "c", levels={"wall_tilt": -5.0, "delay": 10.0,
                                                 "wall_stiffness_scale": 3.0})
    eff = effective_config(condition_config(cfg, Suite("s", {}), combo))
    assert eff.perturbation.wall_tilt.lo == -5.0 and eff.perturbation.delay.lo == 10.0
    assert eff.wall.stiffness == 3.0 * cfg.wall.stiffness
    assert not condition_config(cfg, Suite("s", {}), combo).perturbation.randomised


def test_a_combination_of_one_level_and_nominal_levels_is_that_level_start_for_start():
    cfg = load_experiment("fast", ["evaluation.starts=12", "evaluation.duration=2"])
    suite = Suite("s", {"wall_tilt": (-8.0,)},
                  {"tilt-only": {"wall_tilt": -8.0, "delay": 0.0, "angle_noise": 0.0},
                   "noisy-tilt": {"wall_tilt": -8.0, "angle_noise": 0.05}})
    guide = np.full(cfg.n_states, 18)  # always +x
    guide[::3] = 17
    r = {c.factor: c for c in evaluate_suite(cfg, TableEvaluator(guide), suite)}
    assert r["tilt-only"].outcomes == r["wall_tilt"].outcomes
    assert r["tilt-only"].kind == "combination" and r["tilt-only"].levels["wall_tilt"] == -8.0


# -- the worst seed ---------------------------------------------------------------------------
def test_a_group_reports_the_worst_seed_of_every_condition(tmp_path):
    res = invoke("train", *TINY, "--seeds", "3-5", "--json")
    assert res.exit_code == 0, res.output
    group = Path(json.loads(res.stdout)["group"])
    suite = _suite(tmp_path, "name: w\nfactors:\n  wall_tilt: [-10, 10]\ncombinations:\n"
                   "  hard: {wall_tilt: 10, wall_x_offset: 0.02, delay: 20}\n")
    res = invoke("robustness", group, "--suite", suite, "--json")
    assert res.exit_code == 0, res.output
    col = json.loads(res.stdout)["columns"][0]
    assert col["seeds"] == 3
    for row in col["conditions"]:
        assert row["seeds"] == [3, 4, 5]
        assert row["worst"]["success_rate"] == min(row["per_seed"])
        first = row["per_seed"].index(min(row["per_seed"]))  # the lowest seed among equals
        assert row["worst"]["seed"] == row["seeds"][first]
        assert math.isclose(row["success_rate"], sum(row["per_seed"]) / 3)
    assert [r["kind"] for r in col["conditions"]] == ["nominal", "factor", "factor",
                                                      "combination", "all"]
    again = json.loads(invoke("robustness", group, "--suite", suite, "--json").stdout)
    assert again["columns"] == json.loads(res.stdout)["columns"]  # bit for bit
    text = invoke("robustness", group, "--suite", suite).stdout
    hard = next(r for r in col["conditions"] if r["factor"] == "hard")
    assert (f"| hard | {100 * hard['success_rate']:.1f} % " in text
            and f"worst {100 * hard['worst']['success_rate']:.1f} % "
                f"(seed {hard['worst']['seed']}) |" in text)
    assert "hard: wall_tilt = 10, wall_x_offset = 0.02, delay = 20" in text
    assert (group / "robustness" / "w" / "success_vs_level.png").stat().st_size > 0


@pytest.mark.parametrize("args, needle", [(["--starts", "0"], "--starts = 0"),
                                          (["--eval-seed", "-1"], "--eval-seed = -1"),
                                          (["--duration", "0"], "--duration = 0.0")])
def test_a_bad_budget_is_one_line_naming_its_option(tmp_path, args, needle):
    run = Path(json.loads(invoke("train", *TINY, "--json").stdout)["run_dir"])
    res = invoke("robustness", run, *args)
    assert res.exit_code == 2 and needle in res.stderr, res.output
    assert len(res.stderr.strip().splitlines()) == 1 and not (run / "robustness").exists()


def test_eval_seed_and_starts_set_the_starts_of_every_condition(tmp_path):
    run = Path(json.loads(invoke("train", *TINY, "--json").stdout)["run_dir"])
    suite = _suite(tmp_path, "factors:\n  wall_tilt: [5]\n")
    a = json.loads(invoke("robustness", run, "--suite", suite, "--starts", 5, "--eval-seed", 9,
                          "--json").stdout)
    assert all(r["starts"] == 5 for r in a["columns"][0]["conditions"])
    cfg = load_experiment("fast", ["evaluation.starts=5", "evaluation.seed=9",
                                   "episodes.count=40", "evaluation.duration=2"])
    from forcerl_cli.learners import qtable

    _, agent, _ = qtable.load_run(run)
    direct = evaluate_suite(cfg, TableEvaluator(agent.guide), load_suite(suite))
    assert [r["outcomes"] for r in a["columns"][0]["conditions"]] == [r.outcomes
                                                                      for r in direct]


# -- starts in front of the perturbed wall ------------------------------------------------------
def _outside_and_untouched(ecfg, q):
    """Independent of the start check: at rest at q the tool is in front of the (tilted)
    stage 1, and the wall pushes on it with no force."""
    p = forward_kinematics(ecfg.arm, np.asarray(q, dtype=float))
    tilt = tilt_rad(ecfg)
    u, _ = to_wall_frame(ecfg.wall, tilt, p)
    latch = update_latch(ecfg.wall, to_wall_frame(ecfg.wall, tilt, p), False)
    force = wall_force(ecfg.wall, p, np.zeros(2), latch, tilt, ecfg.perturbation.wall_friction.lo)
    return u < ecfg.wall.x1 and not latch and not force.any()


@pytest.mark.parametrize("levels", [
    {"wall_tilt": -10.0}, {"wall_tilt": 10.0}, {"wall_x_offset": -0.05},
    {"wall_x_offset": 0.02}, {"wall_tilt": -10.0, "wall_x_offset": 0.02},
    {"wall_tilt": 10.0, "wall_x_offset": -0.05}])
def test_every_sampled_start_lies_outside_the_perturbed_wall_on_every_path(levels):
    from forcerl_cli.envs.wallpush import WallPushEnv

    cfg = load_experiment("fast", ["evaluation.starts=300"])
    ccfg = condition_config(cfg, Suite("s", {}), Condition("combination", "c", levels=levels))
    draws, starts = condition_starts(ccfg, perturbation_streams(cfg, 300))
    ecfg = effective_config(ccfg, draws[0])
    assert tilt_rad(ecfg) == math.radians(levels.get("wall_tilt", 0.0))
    assert ecfg.wall.x1 == pytest.approx(cfg.wall.x1 + levels.get("wall_x_offset", 0.0))
    env = WallPushEnv(ecfg)
    beyond = 0
    for q in starts:
        assert _outside_and_untouched(ecfg, q), q
        check_start(ecfg, (float(q[0]), float(q[1])))  # the one check agrees
        env.reset(options={"q": (float(q[0]), float(q[1]))})  # and so does the env's
        beyond += forward_kinematics(ecfg.arm, q)[0] > ecfg.wall.x1
    for i in range(100):  # the env's own sampler (reset without a pose)
        env.reset(seed=i)
        assert _outside_and_untouched(ecfg, env.state[:2])
    if levels.get("wall_tilt", 0.0) != 0.0:
        assert beyond > 0  # starts the untilted wall's check refused, now taken


def test_the_refusal_describes_the_tilted_wall_and_takes_what_lies_in_front_of_it():
    cfg = load_experiment("fast")
    tilted = effective_config(condition_config(
        cfg, Suite("s", {}), Condition("factor", "wall_tilt", -10.0)))
    q = (0.415042, 0.118699)  # tool at (0.607, 0.304) m: beyond x1, in front of the tilted face
    check_start(tilted, q)
    with pytest.raises(EvaluationError, match=r"inside the wall \(stage 1 at x = 0.6 m"):
        check_start(cfg, q)
    inside = _pose(cfg, 0.58, -0.25)  # in front of the untilted face, behind the tilted one
    check_start(cfg, inside)
    with pytest.raises(EvaluationError, match=r"stage 2 at x = 0.65 m, tilted -10 deg about "
                                              r"\(0.6, 0\)\); choose angles"):
        check_start(tilted, inside)


def _pose(cfg, x, y):
    """Joint angles (elbow down) that put the tool at (x, y) [m]."""
    l1, l2 = cfg.arm.l1, cfg.arm.l2
    q2 = math.acos((x * x + y * y - l1 * l1 - l2 * l2) / (2 * l1 * l2))
    q1 = math.atan2(y, x) - math.atan2(l2 * math.sin(q2), l1 + l2 * math.cos(q2))
    assert np.allclose(forward_kinematics(cfg.arm, np.array([q1, q2])), (x, y))
    return q1, q2


def test_an_env_policy_runs_every_tilted_and_moved_condition():
    cfg = load_experiment("fast", ["evaluation.starts=200", "evaluation.duration=0.5"])
    suite = Suite("s", {"wall_tilt": (-10.0, 10.0), "wall_x_offset": (-0.05, 0.02)},
                  {"c": {"wall_tilt": 10.0, "wall_x_offset": 0.02}})
    res = evaluate_suite(cfg, EnvEvaluator(lambda obs: 18), suite)
    assert all(r.n == 200 and sum(r.outcomes.values()) == 200 for r in res)


def test_evaluate_on_an_experiment_with_a_fixed_tilt_and_offset_takes_its_own_starts():
    from forcerl_cli.evaluation.any_policy import evaluate_policy

    cfg = load_experiment("fast", ["perturbation.wall_tilt=-10", "perturbation.wall_x_offset=0.02",
                                   "evaluation.starts=200", "evaluation.duration=0.5"])
    res = evaluate_policy(cfg, lambda obs: 18)  # the env path draws and checks its starts
    assert len(res.starts) == 200


# -- the default suite end to end ---------------------------------------------------------------
EVAL_SEED = 24
"""an evaluation seed whose first starts of the default suite include some beyond the
untilted face x1 (in front of the tilted one): the env path once refused them"""


def test_the_end_to_end_seed_tests_starts_beyond_the_untilted_face():
    cfg = load_experiment("fast", ["evaluation.starts=3", f"evaluation.seed={EVAL_SEED}"])
    suite, beyond = load_suite(), 0
    for condition in suite.conditions():
        ccfg = condition_config(cfg, suite, condition)
        draws, starts = condition_starts(ccfg, perturbation_streams(cfg, 3))
        for d, q in zip(draws, starts, strict=True):
            ecfg = effective_config(ccfg, d)
            beyond += forward_kinematics(ecfg.arm, q)[0] > ecfg.wall.x1
    assert beyond >= 3


@pytest.mark.slow
def test_the_default_suite_runs_on_a_table_run(tmp_path):
    run = Path(json.loads(invoke("train", *TINY, "--json").stdout)["run_dir"])
    res = invoke("robustness", run, "--starts", 4, "--duration", 1, "--eval-seed", EVAL_SEED,
                 "--json")
    assert res.exit_code == 0, res.output
    rows = json.loads(res.stdout)["columns"][0]["conditions"]
    suite = load_suite()
    assert [r["factor"] for r in rows] == [c.name for c in suite.conditions()]
    assert sum(r["kind"] == "combination" for r in rows) == len(suite.combinations)
    assert all(sum(r["outcomes"].values()) == 4 for r in rows)


@pytest.mark.slow
@pytest.mark.parametrize("algorithm", ["dqn", "ppo"])
def test_the_default_suite_runs_on_an_sb3_run(tmp_path, algorithm):
    pytest.importorskip("stable_baselines3")
    extra = (["sb3.learning_starts=50", "sb3.buffer_size=2000"] if algorithm == "dqn"
             else ["sb3.n_steps=64", "sb3.batch_size=32"])
    res = invoke("train", "fast", f"learning.algorithm={algorithm}", *extra,
                 "evaluation.starts=4", "evaluation.duration=1", "-n", 60, "--eval-every", 0,
                 "--json", "--runs-dir", tmp_path / "runs")
    assert res.exit_code == 0, res.output
    summary = json.loads(res.stdout)
    assert summary["env_steps"] >= 200  # a few hundred steps of real training
    res = invoke("robustness", summary["run_dir"], "--starts", 3, "--duration", 1,
                 "--eval-seed", EVAL_SEED, "--json")
    assert res.exit_code == 0, res.output
    rows = json.loads(res.stdout)["columns"][0]["conditions"]
    assert [r["factor"] for r in rows] == [c.name for c in load_suite().conditions()]
    assert all(sum(r["outcomes"].values()) == 3 for r in rows)
