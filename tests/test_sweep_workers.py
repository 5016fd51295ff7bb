"""Who runs a trial: a worker's identity cannot collide.  Two containers
with one hostname see different process tables, so neither reaps the other's live trial by
PID; a reused PID does not keep a dead worker's trial alive; and the worker whose trial was
ended by another worker meanwhile goes on, whatever its objective did (returned, pruned,
failed, interrupted), never dying with ``ValueError: Cannot tell a FAIL trial``."""

import socket
import subprocess
import sys
import uuid

import optuna
import pytest

from forcerl_cli.experiments import optuna_storage
from forcerl_cli.experiments.optuna_storage import (
    open_storage,
    optimize,
    reap_dead_trials,
    worker_tag,
)

S = optuna.trial.TrialState


@pytest.fixture
def study(tmp_path):
    return optuna.create_study(study_name="w", storage=open_storage(
        f"sqlite:///{tmp_path / 'w.db'}"))


def _running(study, tag):
    trial = study.ask()
    study._storage.set_trial_user_attr(trial._trial_id, "worker", tag | {"trial": trial.number})
    return trial


def _dead_pid():
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid


def test_every_worker_process_has_its_own_id():
    out = subprocess.run([sys.executable, "-c",
                          "from forcerl_cli.experiments.optuna_storage import worker_tag\n"
                          "import json; print(json.dumps(worker_tag(0)))"],
                         capture_output=True, text=True, check=True).stdout
    theirs, mine = __import__("json").loads(out), worker_tag(0)
    assert theirs["id"] != mine["id"] and len(mine["id"]) == 32
    assert theirs["host"] == mine["host"] and theirs["machine"] == mine["machine"]
    assert worker_tag(1)["id"] == mine["id"]  # one id per process


def test_a_same_hostname_container_never_reaps_a_live_trial(study):
    """The other container's worker is alive there, and its PID is free here: its trial
    stays running (the storage's heartbeat judges it), where (host, PID) reaped it."""
    other = {"id": uuid.uuid4().hex, "host": socket.gethostname(), "pid": _dead_pid(),
             "machine": "0a1b2c3d-other-container/4026532999", "started": 12345}
    theirs = _running(study, other)
    legacy = _running(study, {"host": socket.gethostname(), "pid": _dead_pid()})
    assert reap_dead_trials(study) == []
    assert study._storage.get_trial(theirs._trial_id).state == S.RUNNING
    assert study._storage.get_trial(legacy._trial_id).state == S.RUNNING


def test_a_dead_or_replaced_worker_of_this_process_table_is_reaped(study):
    here = worker_tag(0)
    child = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        started = optuna_storage._started(child.pid)
        dead = _running(study, here | {"id": uuid.uuid4().hex, "pid": _dead_pid()})
        # the PID now names another process than the one that took the trial
        reused = _running(study, here | {"id": uuid.uuid4().hex, "pid": child.pid,
                                         "started": started - 1})
        alive = _running(study, here | {"id": uuid.uuid4().hex, "pid": child.pid,
                                        "started": started})
        mine = _running(study, here)
        assert sorted(reap_dead_trials(study)) == sorted([dead.number, reused.number])
    finally:
        child.kill()
        child.wait()
    state = {t.number: t.state for t in study.get_trials()}
    assert state[dead.number] == state[reused.number] == S.FAIL
    assert state[alive.number] == state[mine.number] == S.RUNNING
    failure = study._storage.get_trial(dead._trial_id).user_attrs["failure"]
    assert "died mid-trial" in failure and socket.gethostname() in failure


class RefusedError(Exception):
    pass


@pytest.mark.parametrize("then", ["return", "prune", "catch", "interrupt"])
def test_the_losing_worker_goes_on_whatever_its_objective_did(study, then):
    said = []

    def objective(trial):
        trial.suggest_int("cell", 0, 1)
        # another worker fails this trial as dead meanwhile
        study._storage.set_trial_state_values(trial._trial_id, S.FAIL)
        if then == "prune":
            raise optuna.TrialPruned()
        if then == "catch":
            raise RefusedError("sampled values refused")
        if then == "interrupt":
            raise KeyboardInterrupt
        return 1.0

    optimize(study, objective, said.append, n_trials=1, catch=(RefusedError,))
    assert [t.state for t in study.get_trials()] == [S.FAIL]
    assert len(said) == 1 and "ended by another worker" in said[0]


def test_a_bug_in_the_objective_still_shows_as_itself(study):
    def objective(trial):
        study._storage.set_trial_state_values(trial._trial_id, S.FAIL)
        raise RuntimeError("a bug")

    with pytest.raises(RuntimeError, match="a bug"):
        optimize(study, objective, lambda m: None, n_trials=1)
