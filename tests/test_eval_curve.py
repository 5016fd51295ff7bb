"""Evaluation during training: the fast probe equals the protocol, evaluations.csv is
written, carried across resume and plotted; the end of train prints the greedy success."""

import json
from pathlib import Path

import numpy as np
import pytest
from clirun import invoke

from forcerl_cli import load_experiment
from forcerl_cli.evaluation.during_training import TableProbe, eval_interval
from forcerl_cli.evaluation.protocol import Policy, evaluate
from forcerl_cli.rl.learning import AgentState, train
from forcerl_cli.runs.evaluations import EVAL_COLUMNS, read_evaluations, truncate_evaluations


@pytest.fixture
def exp(tmp_path):
    path = tmp_path / "exp.yaml"
    path.write_text("name: exp\nseed: 3\nepisodes:\n  count: 300\n  steps: 6\n"
                    "simulation:\n  step_duration: 0.5\nwall:\n  side_walls: true\n"
                    "learning:\n  terminal: absorb\n  state: tool_position\n"
                    "  success_bonus: 20\n  learning_rate: mean\n")
    return path


def run_train(exp, tmp_path, *extra):
    res = invoke("train", exp, "--json", "--runs-dir", tmp_path / "runs", *extra)
    assert res.exit_code == 0, res.output
    return json.loads(res.stdout)


@pytest.mark.parametrize("preset,episodes", [("fast", 150), ("thesis", 40)])
def test_probe_outcomes_equal_the_protocol(preset, episodes):
    """Stopping a start at success changes no outcome: every category equals evaluate()'s."""
    cfg = load_experiment(preset)
    agent = AgentState.new(cfg)
    for _ in train(cfg, agent, episodes):
        pass
    probe = TableProbe(cfg, 40)
    got = probe.outcomes(agent.guide)
    want = evaluate(cfg, Policy(kind="greedy"), guide=agent.guide, starts=probe.starts)
    assert got == [s.outcome for s in want.starts]
    assert "success" in got or preset == "thesis"


@pytest.mark.parametrize("preset,episodes,overrides", [
    ("fast", 150, []),
    ("thesis", 40, []),
    # sensor noise (the same draws), a command delay, and a horizon that ends mid-step
    ("fast", 150, ["perturbation.angle_noise=0.02", "perturbation.delay=30",
                   "evaluation.duration=5.75"]),
])
def test_probe_success_count_equals_the_protocol(preset, episodes, overrides):
    """The count training records (kernels.greedy_success, stepped by learning_step) is
    the number of starts evaluate() calls a success."""
    cfg = load_experiment(preset, overrides)
    agent = AgentState.new(cfg)
    for _ in train(cfg, agent, episodes):
        pass
    probe = TableProbe(cfg, 40)
    want = evaluate(cfg, Policy(kind="greedy"), guide=agent.guide, starts=probe.starts)
    n_success = sum(s.outcome == "success" for s in want.starts)
    assert probe.successes(agent.guide) == n_success
    assert n_success > 0 or preset == "thesis"


def test_auto_interval_and_off():
    """auto: the table's evaluations (20 starts x 6 s, at 1.5 x the cost) stay <= 10 % of
    its training (1000 x 6 x 0.5 s = 3000 s: one), but at least five; 10 for an SB3 learner
    and for 10,000 table episodes."""
    cfg = load_experiment("fast")
    assert eval_interval(cfg) == 200  # five points, not a lone final one
    assert eval_interval(load_experiment("thesis")) == 200
    assert eval_interval(load_experiment("recommended")) == 1000  # 30,000 s: capped at 10
    assert eval_interval(load_experiment("fast", ["learning.algorithm=dqn"])) == 100
    assert eval_interval(load_experiment("fast", ["episodes.count=10"])) == 2
    assert eval_interval(load_experiment("fast", ["episodes.count=3"])) == 1  # at least 1
    assert eval_interval(cfg, 25) == 25
    assert eval_interval(cfg, -1) is None


def test_train_writes_the_curve_and_prints_greedy_success(exp, tmp_path):
    res = invoke("train", exp, "--eval-every", 100, "--eval-starts", 10, "--runs-dir",
                 tmp_path / "runs")
    assert res.exit_code == 0, res.output
    assert "greedy policy:" in res.stdout and "on 10 evaluation starts" in res.stdout
    run = Path(next((tmp_path / "runs" / "exp").iterdir()))
    ev = read_evaluations(run)
    assert list(ev["episode"]) == [100, 200, 300]
    assert set(ev["n_starts"]) == {10}
    assert np.all(np.diff(ev["env_steps"]) > 0) and np.all(np.diff(ev["wall_seconds"]) >= 0)
    assert np.all((ev["ci_low"] <= ev["success_rate"]) & (ev["success_rate"] <= ev["ci_high"]))
    assert (run / "evaluations.csv").read_text().splitlines()[0] == ",".join(EVAL_COLUMNS)
    # the printed greedy success is the last row
    k = int(ev["successes"][-1])
    assert f"{k / 10:.0%} success" in res.stdout


def test_evaluation_does_not_change_training(exp, tmp_path):
    """The probe draws nothing from the training generator: the same Q-table with it off."""
    a = Path(run_train(exp, tmp_path, "--eval-every", 30)["run_dir"])
    b = Path(run_train(exp, tmp_path, "--eval-every", -1)["run_dir"])
    with np.load(a / "qtable.npz") as x, np.load(b / "qtable.npz") as y:
        assert np.array_equal(x["Q"], y["Q"]) and np.array_equal(x["rng_state"], y["rng_state"])
    assert not (b / "evaluations.csv").exists()


def test_resume_carries_the_curve_on(exp, tmp_path):
    """200 + 100 episodes give the rows of one 300-episode run (all but the wall time)."""
    full = Path(run_train(exp, tmp_path, "--eval-every", 50)["run_dir"])
    part = Path(run_train(exp, tmp_path, "--eval-every", 50, "-n", 200)["run_dir"])
    res = invoke("resume", part, "-n", 100, "--eval-every", 50, "--json")
    assert res.exit_code == 0, res.output
    a, b = read_evaluations(full), read_evaluations(part)
    assert list(b["episode"]) == [50, 100, 150, 200, 250, 300]
    for col in EVAL_COLUMNS:
        if col != "wall_seconds":
            assert np.array_equal(a[col], b[col]), col
    assert np.all(np.diff(b["wall_seconds"]) >= 0)  # the clock continues across resume
    assert json.loads(res.stdout)["greedy_success"] == pytest.approx(b["success_rate"][-1])


def test_resume_drops_rows_of_a_killed_run(exp, tmp_path):
    run = Path(run_train(exp, tmp_path, "--eval-every", 50, "-n", 100)["run_dir"])
    with (run / "evaluations.csv").open("a") as f:  # a row past the checkpoint
        f.write("150,900,1.0,1.0,0.7,1.0,10,10\n")
    truncate_evaluations(run, 100)
    assert list(read_evaluations(run)["episode"]) == [50, 100]


@pytest.mark.slow
def test_report_draws_the_eval_curve(exp, tmp_path):
    run = Path(run_train(exp, tmp_path, "--eval-every", 100)["run_dir"])
    res = invoke("report", run)
    assert res.exit_code == 0, res.output
    png = run / "figures" / "eval_curve.png"
    assert png.exists() and png.read_bytes()[:4] == b"\x89PNG"


@pytest.mark.slow
def test_default_run_has_a_curve_with_its_band(tmp_path):
    """At default settings the curve has five points, the last after the last episode, and
    the figure draws the interval band its legend names."""
    s = run_train("fast", tmp_path)
    run = Path(s["run_dir"])
    assert list(read_evaluations(run)["episode"]) == [200, 400, 600, 800, 1000]
    res = invoke("report", run)
    assert res.exit_code == 0, res.output
    assert (run / "figures" / "eval_curve.png").stat().st_size > 10_000


@pytest.mark.parametrize("n_points", [1, 3])
def test_the_legend_names_only_what_is_drawn(n_points):
    """Two or more evaluations: a filled band and a line; one: an error bar, no band."""
    from forcerl_cli.viz.figures import _curve_with_interval, _plt

    plt = _plt()
    fig, ax = plt.subplots()
    x = np.arange(1, n_points + 1) * 100.0
    y = np.full(n_points, 0.6)
    _curve_with_interval(ax, x, y, y - 0.2, y + 0.1, "C0", "greedy", "95 % interval")
    handles, labels = ax.get_legend_handles_labels()
    bands = [c for c in ax.collections if c.get_label() == "95 % interval"]
    if n_points == 1:
        assert labels == ["greedy (95 % interval)"] and not bands
        (bar,) = ax.containers
        segment = bar.lines[2][0].get_segments()[0]  # the vertical bar of the interval
        assert np.allclose(segment, [[100, 0.4], [100, 0.7]])
    else:
        assert labels == ["95 % interval", "greedy"]
        (band,) = bands
        assert band.get_paths() and len(band.get_paths()[0].vertices) > 2
    plt.close(fig)


def test_seed_option_is_the_seed_override(exp, tmp_path):
    a = run_train(exp, tmp_path, "--seed", 7, "-n", 20)
    b = run_train(exp, tmp_path, "seed=7", "-n", 20)
    assert a["seed"] == b["seed"] == 7
    qa = np.load(Path(a["run_dir"]) / "qtable.npz")["Q"]
    assert np.array_equal(qa, np.load(Path(b["run_dir"]) / "qtable.npz")["Q"])


def test_bad_eval_every_is_one_line(exp, tmp_path):
    res = invoke("train", exp, "evaluation.eval_every=-3", "--runs-dir", tmp_path / "runs")
    assert res.exit_code == 2
    lines = res.output.strip().splitlines()
    assert len(lines) == 1
    assert lines[0].endswith("evaluation.eval_every = -3: must be >= 1, 0 (auto) or -1 (off)")


def test_rerun_gets_the_curve_on_the_episode_timeline(exp, tmp_path, monkeypatch):
    """Each evaluation is one row of /train/greedy/success on the episode timeline."""
    from rerun.chunk import RrdReader

    from forcerl_cli.runs.training import StepSink, train_new
    from forcerl_cli.viz import rerun_log as viz

    monkeypatch.setenv("RERUN", "on")
    cfg = load_experiment(exp)
    rrd = tmp_path / "t.rrd"
    sink = viz.RerunSink(cfg, viz.open_recording("train", save=rrd))
    train_new(tmp_path / "run", cfg, 90, [StepSink(sink)], eval_every=30)
    rows, timelines = 0, set()
    for ch in RrdReader(str(rrd)).stream().to_chunks():
        if ch.entity_path == "/train/greedy/success":
            rows += ch.num_rows
            timelines |= set(ch.timeline_names)
    assert rows == 3 and "episode" in timelines
