"""The run folder owns a run: its lock, its files, one run.json schema and a status that
moves only along the allowed transitions."""

import json

import pytest

from forcerl_cli import load_experiment
from forcerl_cli.io import storage
from forcerl_cli.io.lock import RunLock, RunLockedError
from forcerl_cli.learners.select import learner_for
from forcerl_cli.runs.folder import RUN_KEYS, RunFolder, RunStateError, RunStatus
from forcerl_cli.runs.training import train_run


@pytest.fixture
def cfg(tiny):
    return load_experiment(tiny)


def test_create_writes_every_file_and_holds_the_lock(cfg, tmp_path):
    with RunFolder.create(cfg, tmp_path, command="forcerl train x", learner=learner_for(cfg)) \
            as run:
        names = {p.name for p in run.path.iterdir()}
        assert {"config.yaml", "command.txt", "run.json", "qtable.npz"} <= names
        assert run.status == RunStatus.CREATED
        with pytest.raises(RunLockedError, match="forcerl train x"):
            RunLock(run.path, "other").acquire()
    RunLock(run.path, "other").acquire().release()  # released at the end of the block
    assert (run.path / "command.txt").read_text() == "forcerl train x\n"


def test_run_json_has_one_schema_whatever_the_learner(tiny, tmp_path):
    pytest.importorskip("stable_baselines3")
    infos = []
    for over in ([], ["learning.algorithm=dqn", "sb3.learning_starts=5"]):
        c = load_experiment(tiny, over)
        with RunFolder.create_at(tmp_path / str(len(infos)), c, command="x",
                                 learner=learner_for(c)) as run:
            train_run(run, run.learner, 2)
        infos.append(json.loads((run.path / "run.json").read_text()))
    for info in infos:
        assert set(RUN_KEYS) <= set(info) and info["status"] == "completed"
    assert infos[0]["algorithm"] == "q_learning" and infos[1]["algorithm"] == "dqn"
    assert infos[1]["substeps"] > 0 and infos[0]["env_steps"] > 0


def test_status_refuses_a_transition_its_life_does_not_allow(cfg, tmp_path):
    with RunFolder.create_at(tmp_path / "r", cfg, command="x", learner=learner_for(cfg)) as run:
        with pytest.raises(RunStateError, match="created run cannot become completed"):
            run.set_status(RunStatus.COMPLETED)
        run.set_status(RunStatus.RUNNING)
        run.set_status(RunStatus.COMPLETED)
        with pytest.raises(RunStateError):
            run.set_status(RunStatus.FAILED)
        run.set_status(RunStatus.RUNNING)  # a resume


def test_open_drops_rows_past_the_checkpoint_and_records_the_command(cfg, tmp_path):
    with RunFolder.create_at(tmp_path / "r", cfg, command="first", learner=learner_for(cfg)) \
            as run:
        train_run(run, run.learner, 4)
    with (run.path / "episodes.csv").open("a") as f:  # a writer killed after appending
        f.write("5,0,0,0,0,1,0\n")
    with RunFolder.open(run.path, command="second") as again:
        assert again.learner.episodes_done == 4 and again.status == RunStatus.COMPLETED
    assert storage.count_episode_rows(run.path) == 4
    assert (run.path / "command.txt").read_text().splitlines() == ["first", "second"]


def test_of_all_is_completed_only_when_every_run_is():
    assert RunStatus.of_all(["completed", RunStatus.COMPLETED]) == RunStatus.COMPLETED
    assert RunStatus.of_all(["completed", "created"]) == RunStatus.INTERRUPTED
    assert RunStatus.parse("not started") == RunStatus.CREATED
