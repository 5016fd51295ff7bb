"""Fault suite, storage workers: a signal to ``forcerl sweep`` or ``forcerl study --storage``
mid-trial stops it in one line (exit 130), fails the running trial with its reason (a study
cell is queued again), leaves no trial running, and the same command then finishes the work.

Real processes on a real SQLite storage; the signal is sent once the first run has begun.
"""

import signal

import pytest
from clirun import cli, spawn, wait_for

from forcerl_cli.experiments.optuna_storage import INTERRUPTED
from forcerl_cli.learners.qtable import load_run

optuna = pytest.importorskip("optuna")

States = optuna.trial.TrialState
# recommended: ~3 s per run, long enough to be signalled mid-run, short enough to finish
# on the rerun


def _trials(url, name):
    return optuna.load_study(study_name=name, storage=url).get_trials()


def _stopped(proc, message):
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert err.strip().splitlines()[-1] == message and "Traceback" not in err, err


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_a_signal_fails_the_running_sweep_trial_and_the_command_continues(tmp_path, sig):
    (tmp_path / "space.yaml").write_text("learning.alpha: {low: 0.1, high: 0.5}\n")
    args = ["sweep", "recommended", "evaluation.starts=4", "--space", "space.yaml", "--trials",
            "1", "--seeds", "0", "--study-name", "w"]
    proc = spawn(*args, cwd=tmp_path)
    trial = tmp_path / "runs" / "sweeps" / "w" / "trials" / "0000"
    wait_for(lambda: (trial / "s0" / "run.json").exists(), proc)
    proc.send_signal(sig)
    _stopped(proc, "interrupted: the running trials are marked failed; the same command "
                   "continues the sweep")
    url = f"sqlite:///{tmp_path / 'runs' / 'sweeps' / 'w' / 'sweep.db'}"
    (t,) = _trials(url, "w")
    assert t.state == States.FAIL and t.user_attrs["failure"] == INTERRUPTED
    load_run(trial / "s0")  # the interrupted run's checkpoint is whole

    res = cli(*args, cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    states = [t.state for t in _trials(url, "w")]
    assert states == [States.FAIL, States.COMPLETE]


@pytest.mark.slow
def test_sigterm_queues_the_running_study_cell_again(tmp_path):
    url = f"sqlite:///{tmp_path / 'cells.db'}"
    args = ["study", "recommended", "--starts", "4", "--seeds", "0-1", "--storage", url,
            "--study-name", "c"]
    proc = spawn(*args, cwd=tmp_path)
    wait_for(lambda: list(tmp_path.glob("runs/studies/c/*/s0/run.json")), proc)
    proc.send_signal(signal.SIGTERM)
    _stopped(proc, "interrupted: the running cells are queued again (their runs kept their "
                   "checkpoints); the same command continues the study")
    trials = _trials(url, "c")
    assert not [t for t in trials if t.state == States.RUNNING]
    failed = [t for t in trials if t.state == States.FAIL]
    assert all(t.user_attrs["failure"] == INTERRUPTED for t in failed)
    done = {t.params["cell"] for t in trials if t.state == States.COMPLETE}
    waiting = [t for t in trials if t.state == States.WAITING]
    assert len(done) + len(waiting) == 2  # every cell done or waiting, none lost

    res = cli(*args, "--json", cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    complete = [t.params["cell"] for t in _trials(url, "c") if t.state == States.COMPLETE]
    assert sorted(complete) == [0, 1]  # each cell ran to the end once
