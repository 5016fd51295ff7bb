"""forcerl sweep: space files, the SQLite default with two workers, rungs, show and best,
bad input (one line, exit 2)."""

import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import optuna
import pytest
import yaml
from clirun import all_succeed, invoke

from forcerl_cli import load_experiment
from forcerl_cli.errors import ConfigError
from forcerl_cli.experiments.cells import train_in_rungs
from forcerl_cli.experiments.space import parse_space
from forcerl_cli.io import storage

BASE = load_experiment("fast").to_mapping()
SPACE = """\
learning.success_bonus: {low: 1.0, high: 40.0, log: true}
learning.learning_rate: {choices: [mean, count]}
episodes.count: {low: 20, high: 40, step: 10}
"""


@pytest.fixture
def short(tmp_path):
    """fast with thesis-like short episodes: each trial takes a fraction of a second."""
    exp = tmp_path / "short.yaml"
    exp.write_text("name: short\nlearning: {state: tool_position, success_bonus: 20, "
                   "epsilon_decay: 0.01, epsilon_min: 0.2, terminal: absorb}\n"
                   "wall: {side_walls: true}\nsimulation: {step_duration: 0.5}\n"
                   "episodes: {count: 40, steps: 4}\nevaluation: {starts: 8, duration: 2.0}\n")
    space = tmp_path / "space.yaml"
    space.write_text(SPACE)
    return exp, space



@pytest.mark.parametrize("text, message", [
    ("learning.alpah: {low: 0.1, high: 0.5}", "unknown key learning.alpah; did you mean "
                                              "'learning.alpha'?"),
    ("learnin.alpha: {low: 0.1, high: 0.5}", "unknown key learnin.alpha; did you mean "
                                             "'learning.alpha'?"),
    ("learning.alpha: {low: 0.5, high: 0.5}", "learning.alpha: empty range low = 0.5 >= "
                                              "high = 0.5"),
    ("learning.alpha: {low: fast, high: 0.5}", "learning.alpha.low = 'fast': must be a number"),
    ("episodes.count: {low: 10.5, high: 20}", "episodes.count.low = 10.5: must be an integer"),
    ("learning.state: {low: 1, high: 2}", "learning.state is a str key: give choices"),
    ("learning.alpha: {low: 0.1, high: 2.0}", "learning.alpha = 2.0 gives an invalid "
                                              "experiment: learning.alpha = 2.0: must be in "
                                              "(0, 1]"),
    ("learning.learning_rate: {choices: [mean, often]}", "learning.learning_rate = 'often' "
                                                         "gives an invalid experiment"),
    ("learning.alpha: {low: 0.0, high: 0.5, log: true}", "log range needs low > 0"),
    ("learning.alpha: {lo: 0.1, high: 0.5}", "unknown distribution key 'lo'; did you mean "
                                             "'low'?"),
])
def test_space_errors_name_the_key(text, message):
    import yaml

    with pytest.raises(ConfigError) as err:
        parse_space(yaml.safe_load(text), BASE, "s.yaml")
    assert len(err.value.problems) == 1 and message in err.value.problems[0]


DQN = load_experiment("fast", ["learning.algorithm=dqn"]).to_mapping()


@pytest.mark.parametrize("text, message", [
    ("sb3.lerning_rate: {low: 0.1, high: 0.5}", "unknown key sb3.lerning_rate for dqn; did "
                                                "you mean 'learning_rate'?"),
    ("sb3.seed: {choices: [1, 2]}", "sb3.seed: set by forcerl, not by the experiment"),
    ("sb3.gamma: {low: 0.5, high: 2.0}", "sb3.gamma = 2.0 gives an invalid experiment: "
                                         "sb3.gamma = 2.0: must be in [0, 1]"),
    ("sb3.optimize_memory_usage: {low: 0, high: 1}", "sb3.optimize_memory_usage is a bool "
                                                     "key: give choices, not a range"),
    ("sb3.policy_kwargs: {choices: [{net_arch: [64]}]}", "sb3.policy_kwargs.choices = "
                                                          "[{'net_arch': [64]}]: each choice "
                                                          "must be a number, string, boolean "
                                                          "or null"),
    ("sb3.policy_kwargs.net_arch: {choices: [1]}", "sb3.policy_kwargs.net_arch: give one "
                                                   "hyperparameter, sb3.NAME (values inside "
                                                   "policy_kwargs cannot be searched)"),
])
def test_sb3_space_errors_name_the_key(text, message):
    with pytest.raises(ConfigError) as exc:
        parse_space(yaml.safe_load(text), DQN, "s.yaml")
    (line,) = exc.value.problems
    assert line.startswith(f"s.yaml: {message}"), line


def test_sb3_keys_need_an_sb3_base_and_take_their_constructors_kinds():
    with pytest.raises(ConfigError, match="learning.algorithm is 'q_learning'"):
        parse_space({"sb3.gamma": {"low": 0.8, "high": 0.99}}, BASE)
    sp = parse_space({"sb3.learning_rate": {"low": 1e-4, "high": 1e-2, "log": True},
                      "sb3.batch_size": {"low": 16, "high": 64, "step": 16},
                      "sb3.optimize_memory_usage": {"choices": [False]}}, DQN)
    assert [p.kind for p in sp.params] == ["float", "int", "categorical"]


def test_space_kinds_follow_the_schema():
    import yaml

    sp = parse_space(yaml.safe_load(SPACE), BASE, "s.yaml")
    kinds = {p.key: p.kind for p in sp.params}
    assert kinds == {"learning.success_bonus": "float", "learning.learning_rate": "categorical",
                     "episodes.count": "int"}
    dist = sp.params[2].distribution()
    assert (dist.low, dist.high, dist.step) == (20, 40, 10)


def test_rungs_are_bit_exact_with_oneinvoke(tmp_path):
    cfg = load_experiment("fast", ["episodes.count=30", "episodes.steps=4",
                                   "evaluation.starts=4"])
    seen = []
    a = train_in_rungs(cfg, [3], tmp_path / "a", rung=7,
                       on_rung=lambda ep, m, last: seen.append((ep, last)))
    b = train_in_rungs(cfg, [3], tmp_path / "b")
    assert seen == [(7, False), (14, False), (21, False), (28, False), (30, True)]
    qa = np.load(tmp_path / "a" / "s3" / storage.QTABLE_FILE)
    qb = np.load(tmp_path / "b" / "s3" / storage.QTABLE_FILE)
    assert np.array_equal(qa["Q"], qb["Q"]) and np.array_equal(qa["visits"], qb["visits"])
    assert a.success[-1] == b.success[-1]
    rows = (tmp_path / "a" / "rungs.csv").read_text().splitlines()
    assert rows[0].startswith("episodes,n_starts,mean_success,s3") and len(rows) == 6


@pytest.mark.slow
def test_sqlite_default_two_jobs_show_and_best(tmp_path, short, monkeypatch):
    monkeypatch.chdir(tmp_path)
    exp, space = short
    r = invoke("sweep", exp, "--space", space, "--trials", 6, "--seeds", "0-1", "--jobs", 2,
             "--rung", 10, "--rung-starts", 4, "--json")
    assert r.exit_code == 0, r.output
    db = tmp_path / "runs" / "sweeps" / "short-space" / "sweep.db"
    study = optuna.load_study(study_name="short-space", storage=f"sqlite:///{db}")
    trials = study.get_trials()
    done = [t for t in trials if t.state in (optuna.trial.TrialState.COMPLETE,
                                             optuna.trial.TrialState.PRUNED)]
    assert len(done) == 6
    assert all(t.state != optuna.trial.TrialState.RUNNING for t in trials)
    assert len({t.user_attrs["folder"] for t in done}) == 6
    for t in done:
        group = tmp_path / t.user_attrs["folder"]
        assert (group / "group.json").is_file() and (group / "rungs.csv").is_file()
        assert (group / "s0" / storage.QTABLE_FILE).is_file()
    # the same command again: the study already has its trials, nothing more is run
    r = invoke("sweep", exp, "--space", space, "--trials", 6, "--seeds", "0-1", "--rung", 10,
             "--rung-starts", 4, "-q")
    assert r.exit_code == 0, r.output
    assert len(study.get_trials()) == len(trials)

    r = invoke("sweep", "show", "short-space")
    assert r.exit_code == 0, r.output
    assert "| trial | value |" in r.stdout and "optimisation_history.png" in r.stdout
    r = invoke("sweep", "best", "short-space", "--out", tmp_path / "best.yaml")
    assert r.exit_code == 0, r.output
    best = load_experiment(tmp_path / "best.yaml")
    top = max((t for t in trials if t.value is not None), key=lambda t: (t.value, -t.number))
    assert best.episodes.count == top.params["episodes.count"]
    assert best.learning.learning_rate == top.params["learning.learning_rate"]
    r = invoke("train", tmp_path / "best.yaml", "-n", 2, "--no-trace", "-q")
    assert r.exit_code == 0, r.output


def test_same_name_with_another_space_is_refused(tmp_path, short, monkeypatch):
    monkeypatch.chdir(tmp_path)
    exp, space = short
    args = ("sweep", exp, "--space", space, "--trials", 1, "--seeds", "0", "--rung", 20,
            "--study-name", "s", "-q")
    assert invoke(*args).exit_code == 0
    space.write_text(SPACE.replace("40.0", "50.0"))
    r = invoke(*args)
    assert r.exit_code == 2
    assert r.stderr.strip() == ("error: study 's' in sqlite:///runs/sweeps/s/sweep.db was "
                                "created with another space; pick another --study-name (or "
                                "delete the study)")


def test_bad_space_and_unreachable_storage_are_one_line(tmp_path, short, monkeypatch):
    monkeypatch.chdir(tmp_path)
    exp, space = short
    space.write_text("episodes.count: {low: 40, high: 20}\n")
    r = invoke("sweep", exp, "--space", space, "--trials", 1)
    assert r.exit_code == 2 and r.stderr.count("\n") == 1
    assert "episodes.count: empty range low = 40 >= high = 20" in r.stderr
    space.write_text(SPACE)
    # nothing listens on port 9 of localhost: refused at once; the connect timeout bounds
    # an unroutable host (a subprocess with a timeout guards against a hang)
    t0 = time.monotonic()
    out = subprocess.run([sys.executable, "-m", "forcerl_cli", "sweep", str(exp), "--space",
                          str(space), "--storage", "postgresql://u:secret@127.0.0.1:9/db"],
                         capture_output=True, text=True, timeout=60, cwd=tmp_path)
    assert out.returncode == 2 and out.stderr.count("\n") == 1, out.stderr
    assert out.stderr.startswith("error: --storage postgresql://u@127.0.0.1:9/db: cannot open")
    assert "secret" not in out.stderr
    assert time.monotonic() - t0 < 60
    r = invoke("sweep", exp, "--space", space, "--storage", "ftp://x")
    assert r.exit_code == 2 and "cannot open the database" in r.stderr
    r = invoke("sweep", "show", "nothere")
    assert r.exit_code == 2 and "no sweep 'nothere'" in r.stderr


def test_journal_file_storage(tmp_path, short, monkeypatch):
    monkeypatch.chdir(tmp_path)
    exp, space = short
    url = f"journal:{tmp_path / 'sweep.log'}"
    r = invoke("sweep", exp, "--space", space, "--trials", 2, "--seeds", "0", "--rung", 20,
             "--storage", url, "--study-name", "j", "-q")
    assert r.exit_code == 0, r.output
    r = invoke("sweep", "show", "j", "--storage", url, "--json")
    assert r.exit_code == 0, r.output
    import json

    out = json.loads(r.stdout)
    assert sum(out["states"].get(k, 0) for k in ("COMPLETE", "PRUNED")) == 2


POP = """
import sys, time, warnings
import optuna
warnings.simplefilter("ignore")
from forcerl_cli.experiments.optuna_storage import open_storage
study = optuna.load_study(study_name="queue", storage=open_storage(sys.argv[1]))
start = float(sys.argv[2])
while time.time() < start:
    pass
got = []
while (tid := study._pop_waiting_trial_id()) is not None:
    got.append(tid)
print(" ".join(map(str, got)))
"""


@pytest.mark.slow
def test_sqlite_hands_each_waiting_trial_to_one_process(tmp_path):
    """Four processes take waiting trials from one SQLite study at once: each trial goes to
    exactly one of them (SQLite ignores FOR UPDATE; without the storage's BEGIN IMMEDIATE
    about a fifth of the trials went to two processes)."""
    from forcerl_cli.experiments.optuna_storage import open_storage

    url = f"sqlite:///{tmp_path / 'queue.db'}"
    study = optuna.create_study(study_name="queue", storage=open_storage(url))
    for i in range(100):
        study.enqueue_trial({"cell": i})
    start = time.time() + 3.0  # every process popping from the same moment on
    procs = [subprocess.Popen([sys.executable, "-c", POP, url, str(start)],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for _ in range(4)]
    popped = [int(t) for out in all_succeed(procs, timeout=300) for t in out.split()]
    assert sorted(popped) == sorted(t._trial_id for t in study.get_trials())


def test_a_trial_ended_by_another_worker_meanwhile_is_survived(tmp_path):
    """The worker whose trial was failed as stale while it ran (another worker's heartbeat
    check) drops its result and goes on with the next waiting trial, without a traceback."""
    from forcerl_cli.experiments.optuna_storage import open_storage, optimize

    study = optuna.create_study(study_name="q", storage=open_storage(
        f"sqlite:///{tmp_path / 'q.db'}"))
    for i in range(2):
        study.enqueue_trial({"cell": i})
    said = []

    def objective(trial):
        cell = trial.suggest_int("cell", 0, 1)
        if cell == 0:  # as if another worker failed this trial as stale meanwhile
            study._storage.set_trial_state_values(trial._trial_id,
                                                  optuna.trial.TrialState.FAIL)
        return float(cell)

    for _ in range(2):  # the worker loop: optimize until no trial is waiting
        optimize(study, objective, said.append, n_trials=1)
    S = optuna.trial.TrialState
    assert [t.state for t in study.get_trials()] == [S.FAIL, S.COMPLETE]
    assert len(said) == 1 and "ended by another worker" in said[0]


def test_a_sweep_over_sb3_hyperparameters_trains_real_agents(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "sb3.yaml").write_text("sb3.learning_rate: {low: 1.0e-4, high: 1.0e-2, log: "
                                       "true}\nsb3.gamma: {low: 0.8, high: 0.99}\n")
    r = invoke("sweep", "fast", "learning.algorithm=dqn", "episodes.count=10",
               "evaluation.starts=4", "sb3.learning_starts=20", "sb3.buffer_size=2000",
               "--space", "sb3.yaml", "--trials", 2, "--seeds", "0", "--study-name", "d", "-q")
    assert r.exit_code == 0, r.output
    r = invoke("sweep", "best", "d", "--out", tmp_path / "best.yaml")
    assert r.exit_code == 0, r.output
    db = tmp_path / "runs" / "sweeps" / "d" / "sweep.db"
    best = optuna.load_study(study_name="d", storage=f"sqlite:///{db}").best_trial
    cfg = load_experiment(tmp_path / "best.yaml")
    assert cfg.learning.algorithm == "dqn"
    assert cfg.sb3["learning_rate"] == best.params["sb3.learning_rate"]
    assert cfg.sb3["gamma"] == best.params["sb3.gamma"]
    assert cfg.sb3["buffer_size"] == 2000  # the base experiment's own values are kept
    model = Path(best.user_attrs["folder"]) / "s0" / "sb3_checkpoint.npz"
    assert model.is_file()  # a real SB3 agent was trained and saved


@pytest.mark.parametrize("name, overrides", [
    ("fast-learning", []), ("fast-refined", []), ("fast-robust", []),
    ("dqn", ["learning.algorithm=dqn"]),
])
def test_the_shipped_space_files_are_valid(name, overrides):
    from forcerl_cli.experiments.space import load_space

    root = Path(__file__).resolve().parents[1]
    space = load_space(root / "experiments" / "spaces" / f"{name}.yaml",
                       load_experiment("fast", overrides).to_mapping())
    assert space.params


def test_importances_are_ped_anova_and_quiet():
    import warnings

    from forcerl_cli.experiments.sweep_report import IMPORTANCE, importances

    optuna.logging.set_verbosity(optuna.logging.ERROR)
    study = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=0),
                                direction="maximize")
    study.optimize(lambda t: t.suggest_float("x", 0, 1) + 0 * t.suggest_float("y", 0, 1),
                   n_trials=12)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        imp = importances(study)
    assert IMPORTANCE == "PED-ANOVA" and not caught
    assert set(imp) == {"x", "y"} and imp["x"] > imp["y"]


def test_a_space_file_that_is_not_a_mapping_says_what_it_must_hold(tmp_path):
    from forcerl_cli.experiments.space import load_space

    f = tmp_path / "s.yaml"
    f.write_text("- learning.alpha\n")
    with pytest.raises(ConfigError) as exc:
        load_space(f, BASE)
    assert exc.value.problems == [
        f"{f}: the file must hold a mapping of dotted keys to distributions, e.g. "
        "'learning.alpha: {low: 0.05, high: 0.5}', got ['learning.alpha']"]


def test_without_optuna_installed_one_line(tmp_path, monkeypatch):
    """Simulated: importing optuna fails (sys.modules entry None), as without the sweep
    extra; a local study needs no Optuna."""
    monkeypatch.chdir(tmp_path)
    monkeypatch.setitem(sys.modules, "optuna", None)
    hint = "needs Optuna, which is not installed: pip install -e '.[sweep]'"
    for args in (["sweep", "fast", "--space", "s.yaml", "--trials", 1], ["sweep", "show", "x"],
                 ["study", "thesis", "--seeds", "0", "--storage", "sqlite:///q.db",
                  "--study-name", "q"]):
        r = invoke(*args)
        assert r.exit_code == 2 and r.stderr.count("\n") == 1 and hint in r.stderr, r.output
    r = invoke("study", "thesis", "--seeds", "0", "--episodes", 2, "--starts", 2, "--json")
    assert r.exit_code == 0, r.output
