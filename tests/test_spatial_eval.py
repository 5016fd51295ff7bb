"""The spatial test protocol (``evaluation.spatial``), ``forcerl evaluate`` and ``forcerl
robustness`` of spatial runs and experiments."""

import json
from pathlib import Path

import numpy as np
import pytest
from clirun import invoke

from forcerl_cli import load_experiment
from forcerl_cli.errors import ConfigError
from forcerl_cli.evaluation.robustness import check_suite
from forcerl_cli.evaluation.spatial import (
    builtin_policy,
    evaluate_spatial_policy,
    load_spatial_suite,
    spatial_draw,
)


@pytest.fixture(scope="module")
def cfg():
    """The panda scene with the actions the scripted policy below is made for (26
    directions of 10 N), whatever the preset's learner prefers."""
    return load_experiment("panda", ["control.n_actions=26", "control.force=10",
                                     "evaluation.duration=2"])


def towards_opening(cfg, gain=100.0, damping=10.0):
    """A scripted policy that knows where the nominal opening is: the force direction
    nearest to a push towards it (a PD term on the tool's observed position and velocity)
    and down."""
    from forcerl_cli.sim.spatial import SpatialArm

    arm = SpatialArm(cfg, n_copies=1)
    names = list(arm.obs_names)
    pos = [names.index(n) for n in ("tool_x", "tool_y", "tool_z")]
    vel = [names.index(n) for n in ("tool_vx", "tool_vy", "tool_vz")]
    sc = cfg.scene
    goal = np.array([sc.plate_x + sc.opening_u, sc.plate_y + sc.opening_v, 0.0])
    directions = arm.directions

    def act(obs):
        err = goal - obs[:, pos]
        err[:, 2] = 0.0
        want = gain * err - damping * obs[:, vel]
        want[:, 2] = -1.0
        return np.argmax(want @ directions.T / np.linalg.norm(want, axis=1, keepdims=True),
                         axis=1)

    return act


def test_a_scripted_policy_succeeds_on_the_nominal_plate_and_a_shifted_plate_defeats_it(cfg):
    act = towards_opening(cfg)
    nominal = evaluate_spatial_policy(cfg, act, n_starts=12, name="scripted")
    assert nominal.success_rate >= 0.9, nominal.summary()
    s = nominal.summary()
    assert 0 < s["median_time_to_success_s"] <= cfg.evaluation.duration
    assert s["median_peak_force_n"] >= cfg.simulation.force_threshold
    lo, hi = nominal.success_ci95
    assert lo <= nominal.success_rate <= hi
    beyond = cfg.scene.opening_half + 0.02  # the opening moved past where the policy aims
    draw = spatial_draw(cfg) | {"plate_shift_x": beyond}
    shifted = evaluate_spatial_policy(cfg, act, n_starts=12, draw=draw, name="scripted")
    assert shifted.successes == 0
    assert shifted.outcome_counts()["stage1_only"] > 0  # it pressed the plate instead


def test_same_arguments_same_result_whatever_the_batching(cfg):
    """Starts, each start's sensor noise and the random policy come from the evaluation
    seed: two evaluations agree bit for bit, and a policy of the observations alone gets
    the same result in batches of 3 copies as all at once; another seed gives other
    starts."""
    draw = spatial_draw(cfg) | {"ft_noise": 1.0, "joint_noise": 0.01}
    rows = []
    for _ in range(2):
        _, act = builtin_policy(cfg, "random")
        r = evaluate_spatial_policy(cfg, act, n_starts=7, draw=draw)
        rows.append([s.row() for s in r.starts])
    assert rows[0] == rows[1]
    scripted = [evaluate_spatial_policy(cfg, towards_opening(cfg), n_starts=7, draw=draw,
                                        chunk=chunk).starts for chunk in (128, 3)]
    assert scripted[0] == scripted[1]
    _, act = builtin_policy(cfg, "random")
    other = evaluate_spatial_policy(cfg, act, n_starts=7, seed=cfg.evaluation.seed + 1)
    assert [s.start for s in other.starts] != [s.start for s in scripted[0]]


def test_the_spatial_suite_validates_and_names_a_misspelt_factor(tmp_path, cfg):
    check_suite(cfg, load_spatial_suite())  # the shipped suite fits the preset
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: bad\nfactors:\n  plate_shiftx: [0, 0.01]\n  wall_tilt: [5]\n")
    with pytest.raises(ConfigError) as err:
        load_spatial_suite(bad)
    text = "\n".join(err.value.problems)
    assert "plate_shiftx" in text and "did you mean 'plate_shift_x'" in text
    assert "wall_tilt" in text  # a planar factor is not a spatial one
    late = tmp_path / "late.yaml"
    late.write_text("name: late\nfactors:\n  delay: [0.003]\n")  # not a multiple of dt
    with pytest.raises(ConfigError, match="delay"):
        check_suite(cfg, load_spatial_suite(late))


@pytest.mark.slow
def test_evaluate_and_robustness_of_a_tiny_spatial_run(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    res = invoke("train", "panda", "episodes.count=16", "evaluation.starts=4",
                 "evaluation.eval_starts=4", "--quiet", "--runs-dir", "runs")
    assert res.exit_code == 0, res.output
    (run,) = Path("runs/panda").iterdir()
    res = invoke("evaluate", run, "--baselines", "--json")
    assert res.exit_code == 0, res.output
    summary = json.loads(res.stdout)
    assert summary["policy"] == "greedy" and summary["n_starts"] == 4
    assert summary["episodes_done"] == 16
    down = f"constant:{load_experiment('panda').control.n_actions - 1}"  # the -z pole
    assert [b["policy"] for b in summary["baselines"]] == ["random", down]
    assert json.loads((run / "eval" / "greedy" / "summary.json").read_text()) == summary
    assert len((run / "eval" / "greedy" / "starts.csv").read_text().splitlines()) == 5
    res = invoke("evaluate", run, "--lookup", "substep")
    assert res.exit_code == 2 and "--lookup: not for a spatial experiment" in res.stderr
    suite = tmp_path / "small.yaml"
    suite.write_text("name: small\nfactors:\n  plate_shift_x: [0, 0.03]\n"
                     "combinations:\n  far-noisy: {plate_shift_y: 0.03, ft_noise: 1.0}\n")
    res = invoke("robustness", run, "--suite", suite, "--starts", "3", "--duration", "0.5",
                 "--json")
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout)
    names = [c["factor"] for c in out["columns"][0]["conditions"]]
    assert names == ["nominal", "plate_shift_x", "plate_shift_x", "far-noisy", "all"]
    assert all(c["starts"] == 3 for c in out["columns"][0]["conditions"])
    folder = run / "robustness" / "small"
    assert (folder / "table.md").is_file() and (folder / "success_vs_level.png").is_file()


def test_evaluate_a_builtin_policy_on_the_spatial_experiment(tmp_path):
    res = invoke("evaluate", "--experiment", "panda", "--policy", "random", "--starts", "3",
                 "--duration", "0.5", "--out", tmp_path, "--json")
    assert res.exit_code == 0, res.output
    summary = json.loads(res.stdout)
    assert summary["policy"] == "random" and summary["n_starts"] == 3
    assert (tmp_path / "eval" / "random-starts3-0.5s" / "summary.json").is_file()
    res = invoke("evaluate", "--experiment", "panda", "--policy", "constant:26")
    assert res.exit_code == 2 and "constant:K" in res.stderr
    assert len(res.stderr.strip().splitlines()) == 1
