"""forcerl sweep on a real PostgreSQL server started by the tests (as ``nobody`` when root):
two worker processes share one study; a worker killed mid-trial has its trial failed and
run again."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import optuna
import pytest
from clirun import all_succeed, spawn, wait_for
from pgserver import available, postgres_server, stop

pytestmark = [pytest.mark.slow,
              pytest.mark.skipif(not available(), reason="PostgreSQL binaries not found")]

EXPERIMENT = ("name: short\nlearning: {state: tool_position, success_bonus: 20, "
              "epsilon_decay: 0.01, epsilon_min: 0.2, terminal: absorb}\n"
              "wall: {side_walls: true}\nsimulation: {step_duration: 0.5}\n"
              "episodes: {count: COUNT, steps: 4}\nevaluation: {starts: 8, duration: 2.0}\n")
ENV = dict(os.environ, RERUN="off", PYTHONPATH=str(Path(__file__).resolve().parents[1]))


@pytest.fixture(scope="module")
def pg_url():
    with postgres_server() as url:
        yield url


def _worker(tmp_path, url, name, trials, *extra):
    return subprocess.Popen(
        [sys.executable, "-m", "forcerl_cli", "sweep", "short.yaml", "--space", "space.yaml",
         "--storage", url, "--study-name", name, "--trials", str(trials), "--seeds", "0-1",
         *map(str, extra)], cwd=tmp_path, env=ENV, stdout=subprocess.PIPE,
        stderr=subprocess.PIPE, text=True)


def _study(url, name):
    from forcerl_cli.experiments.optuna_storage import open_storage

    return optuna.load_study(study_name=name, storage=open_storage(url))


def _setup(tmp_path, count, space):
    (tmp_path / "short.yaml").write_text(EXPERIMENT.replace("COUNT", str(count)))
    (tmp_path / "space.yaml").write_text(space)


def test_two_workers_share_the_trials(tmp_path, pg_url):
    _setup(tmp_path, 40, "learning.success_bonus: {low: 1.0, high: 40.0, log: true}\n"
                         "episodes.count: {low: 20, high: 60, step: 10}\n")
    workers = [_worker(tmp_path, pg_url, "shared", 10, "--rung", 10, "--rung-starts", 4, "-q")
               for _ in range(2)]
    all_succeed(workers)
    trials = _study(pg_url, "shared").get_trials()
    S = optuna.trial.TrialState
    done = [t for t in trials if t.state in (S.COMPLETE, S.PRUNED)]
    assert len(done) == 10  # the requested trials, none lost
    assert not [t for t in trials if t.state in (S.RUNNING, S.WAITING)]
    # a trial beyond the 10th (two workers asking at once) is marked, never run
    extra = [t for t in trials if t.state == S.FAIL]
    assert all(t.user_attrs.get("surplus") for t in extra)
    folders = [t.user_attrs["folder"] for t in done]
    assert len(set(folders)) == 10  # no trial ran twice
    for t in done:
        assert json.loads((Path(t.user_attrs["folder"]) / "group.json").read_text())[
            "sweep_trial"] == t.number


@pytest.mark.parametrize("where", ["this host", "another host"])
def test_killed_worker_trial_is_failed_and_retried(tmp_path, pg_url, where):
    """A worker killed mid-trial: on this host the next worker sees its process is gone; on
    another host (its trial tagged with another host name) only the storage's heartbeat
    tells, once the trial's heartbeat is older than the grace period."""
    name = "killed-" + where.split()[0]
    _setup(tmp_path, 3000, "learning.learning_rate: {choices: [mean, count]}\n")
    args = ("--rung", 100, "--rung-starts", 4, "--pruner", "none", "--heartbeat", 1, "-q")
    a = _worker(tmp_path, pg_url, name, 2, *args)
    study, victim = None, None
    deadline = time.monotonic() + 300
    while victim is None and time.monotonic() < deadline:
        time.sleep(0.5)
        try:
            study = study or _study(pg_url, name)
        except Exception:  # not created yet
            continue
        running = study.get_trials(states=(optuna.trial.TrialState.RUNNING,))
        victim = next((t for t in running if "folder" in t.user_attrs), None)
    assert victim is not None, "worker A never started a trial"
    # wait until the trial has trained something, then kill the worker outright
    rungs = __import__("pathlib").Path(victim.user_attrs["folder"]) / "rungs.csv"
    while not rungs.exists() and time.monotonic() < deadline:
        time.sleep(0.2)
    a.send_signal(signal.SIGKILL)
    a.wait()
    if where == "another host":
        study._storage.set_trial_user_attr(victim._trial_id, "worker", {
            "host": "another-machine.invalid", "pid": 1, "trial": victim.number})
    b = _worker(tmp_path, pg_url, name, 2, *args)
    _, err = b.communicate(timeout=600)
    assert b.returncode == 0, err
    trials = {t.number: t for t in study.get_trials()}
    S = optuna.trial.TrialState
    assert trials[victim.number].state == S.FAIL
    if where == "this host":
        assert "died mid-trial" in trials[victim.number].user_attrs["failure"]
    retried = [t for t in trials.values() if t.user_attrs.get("retry_of") == victim.number]
    assert len(retried) == 1 and retried[0].state == S.COMPLETE
    assert retried[0].params == victim.params
    assert sum(t.state == S.COMPLETE for t in trials.values()) == 2
    assert not [t for t in trials.values() if t.state in (S.RUNNING, S.WAITING)]


def test_study_cells_shared_over_postgres(tmp_path, pg_url):
    cmd = [sys.executable, "-m", "forcerl_cli", "study", "thesis", "--seeds", "0-3",
           "--episodes", "5", "--starts", "4", "--json", "--storage", pg_url,
           "--study-name", "cells"]
    workers = [subprocess.Popen(cmd + ["--runs-dir", f"w{i}"], cwd=tmp_path, env=ENV,
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
               for i in range(2)]
    rows = [json.loads(out)["rows"] for out in all_succeed(workers)]
    assert rows[0][0]["success_per_seed"] == rows[1][0]["success_per_seed"]
    assert len(rows[0][0]["success_per_seed"]) == 4
    done = _study(pg_url, "cells").get_trials(states=(optuna.trial.TrialState.COMPLETE,))
    assert sorted(t.params["cell"] for t in done) == [0, 1, 2, 3]


def test_a_database_lost_mid_sweep_is_one_line(tmp_path):
    (tmp_path / "space.yaml").write_text("learning.alpha: {low: 0.1, high: 0.5}\n")
    with postgres_server("lost") as url:
        proc = spawn("sweep", "recommended", "evaluation.starts=4", "--space", "space.yaml",
                     "--trials", "3", "--seeds", "0", "--storage", url, "--study-name", "l",
                     cwd=tmp_path)
        wait_for(lambda: list(tmp_path.glob("runs/sweeps/l/trials/0000/s0/run.json")), proc)
        stop(url)
        out, err = proc.communicate(timeout=120)
    assert proc.returncode == 2, err
    last = err.strip().splitlines()[-1]
    assert last.startswith(f"error: --storage {url}: the database failed mid-run (") and \
        last.endswith("the runs keep their checkpoints, and the same command continues once "
                      "it works again")
    assert "Traceback" not in err
