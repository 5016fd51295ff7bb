"""Files a run folder reads back and writes: nothing opened
through a symbolic link, no file left without its header by a full disk, episodes.csv and
evaluations.csv checked before a resume appends to them, run.json checked against
episodes.csv for every learner, no evaluation result replaced by a different one, and two
runs started in the same second each in their own folder."""

import contextlib
import json
import os
import shutil
from pathlib import Path

import pytest
from clirun import cli, invoke, one_error_line

from forcerl_cli.config import load_experiment
from forcerl_cli.errors import CheckpointError, StorageError
from forcerl_cli.io import storage
from forcerl_cli.learners.select import learner_for
from forcerl_cli.runs import evaluations
from forcerl_cli.runs.folder import RunFolder
from forcerl_cli.runs.training import train_run
from forcerl_cli.sim.layouts import EPISODES


def exit_2_one_line(res):
    assert res.exit_code == 2, (res.exit_code, res.output, res.exception)
    err = res.stderr.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: "), res.stderr
    return err[0]


@pytest.fixture(scope="module")
def base_run(tmp_path_factory):
    root = tmp_path_factory.mktemp("base")
    exp = root / "exp.yaml"
    exp.write_text("name: exp\nseed: 3\nlearning:\n  replay_sweeps: 1\nepisodes:\n"
                   "  count: 30\n  steps: 6\nsimulation:\n  step_duration: 0.5\n"
                   "evaluation:\n  eval_every: 10\n")
    res = invoke("train", exp, "--json", "--no-trace", "--runs-dir", root / "runs")
    assert res.exit_code == 0, res.output
    return Path(json.loads(res.stdout)["run_dir"])


@pytest.fixture
def run(base_run, tmp_path):
    d = tmp_path / "run"
    shutil.copytree(base_run, d)
    return d


# -- no file of a run folder opened through a link ------------------------------
@pytest.mark.parametrize("name", [".lock", "episodes.csv", "command.txt", "evaluations.csv"])
def test_a_symlink_in_a_run_folder_is_never_written_through(run, tmp_path, name):
    victim = tmp_path / "victim.txt"  # a copy of the file it replaces: reads would pass
    if (run / name).exists():
        shutil.move(run / name, victim)
    else:
        victim.write_text("precious\n")
    before = victim.read_bytes()
    (run / name).symlink_to(victim)
    line = exit_2_one_line(invoke("resume", run, "-n", "5", "--no-trace", "-q"))
    assert "symbolic link" in line and name in line
    assert victim.read_bytes() == before


def test_appends_refuse_a_link_and_write_the_header_once(tmp_path):
    target = tmp_path / "t"
    target.write_text("x")
    (tmp_path / "l").symlink_to(target)
    with pytest.raises(StorageError, match="symbolic link"):
        storage.append_text(tmp_path / "l", "y\n")
    assert target.read_text() == "x"
    storage.append_text(tmp_path / "f", "1\n", header="h\n")
    storage.append_text(tmp_path / "f", "2\n", header="h\n")
    assert (tmp_path / "f").read_text() == "h\n1\n2\n"
    assert evaluations.EVALUATIONS_FILE == "evaluations.csv"


# -- a corrupt episodes.csv or evaluations.csv is refused, never appended to -----
EPISODE_CRAFTS = {
    "garbage header": lambda t: "garbage,header\n" + t.split("\n", 1)[1],
    "NaN": lambda t: t.replace("\n2,", "\nnan,", 1),
    "extra column": lambda t: "\n".join(ln + ",0" if i else ln
                                        for i, ln in enumerate(t.split("\n")) if ln) + "\n",
    "empty": lambda t: "",
}


@pytest.mark.parametrize("how", list(EPISODE_CRAFTS))
def test_resume_refuses_a_corrupt_episodes_csv(run, how):
    path = run / "episodes.csv"
    path.write_text(EPISODE_CRAFTS[how](path.read_text()))
    before = path.read_bytes()
    line = exit_2_one_line(invoke("resume", run, "-n", "5", "--no-trace", "-q"))
    assert "episodes.csv" in line
    assert path.read_bytes() == before  # nothing appended


EVAL_CRAFTS = {
    "garbage": lambda t: "\x00garbage;;\nnot,a,row\n",
    "NaN": lambda t: t.replace(t.split("\n")[1].split(",")[3], "nan", 1),
    "extra column": lambda t: t.replace("\n", ",1\n"),
    "missing column": lambda t: "\n".join(ln.rsplit(",", 1)[0]
                                          for ln in t.split("\n") if ln) + "\n",
}


@pytest.mark.parametrize("how", list(EVAL_CRAFTS))
def test_a_corrupt_evaluations_csv_is_one_line_on_resume_and_report(run, tmp_path, how):
    path = run / "evaluations.csv"
    path.write_text(EVAL_CRAFTS[how](path.read_text()))
    before = path.read_bytes()
    line = exit_2_one_line(invoke("resume", run, "-n", "5", "--no-trace", "-q"))
    assert "evaluations.csv" in line
    assert path.read_bytes() == before
    line = exit_2_one_line(invoke("report", run))
    assert "evaluations.csv" in line


def test_read_evaluations_checks_what_it_reads(run):
    cols = evaluations.read_evaluations(run)
    assert list(cols["episode"]) == [10, 20, 30]
    path = run / "evaluations.csv"
    text = path.read_text()
    for bad in (text.replace(",", ";"), text.replace("\n10,", "\n-10,", 1),
                text + "40,1,1.0,0.5,0.1,0.9,7,5\n", text + "5,1,1.0,0.5,0.1,0.9,1,5\n",
                text + "40,1,1.0,1.5,0.1,0.9,1,5\n", text + "40,1,1.0,inf,0.1,0.9,1,5\n"):
        path.write_text(bad)
        with pytest.raises(CheckpointError, match="evaluations.csv"):
            evaluations.read_evaluations(run)


# -- an SB3 run's run.json is checked against episodes.csv ----------------------
@pytest.fixture(scope="module")
def sb3_run(tmp_path_factory):
    pytest.importorskip("stable_baselines3")
    root = tmp_path_factory.mktemp("sb3")
    res = invoke("train", "fast", "learning.algorithm=a2c", "sb3.n_envs=4", "sb3.n_steps=4",
                 "-n", 12, "--eval-every", 6, "--eval-starts", 3, "--no-trace", "--json",
                 "--runs-dir", root / "runs")
    assert res.exit_code == 0, res.output
    return Path(json.loads(res.stdout)["run_dir"])


@pytest.mark.parametrize("how", ["episodes_done 10**15", "empty CSV", "no CSV", "NaN row"])
def test_an_sb3_run_json_must_agree_with_episodes_csv(sb3_run, tmp_path, how):
    run = tmp_path / "run"
    shutil.copytree(sb3_run, run)
    info = json.loads((run / "run.json").read_text())
    assert info["episodes_done"] == 12
    csv = run / "episodes.csv"
    if how == "episodes_done 10**15":
        info["episodes_done"] = 10**15  # the hashes still match: only the count is crafted
        (run / "run.json").write_text(json.dumps(info))
    elif how == "empty CSV":
        csv.write_text("")
    elif how == "no CSV":
        csv.unlink()
    else:
        csv.write_text(csv.read_text().replace("\n3,", "\nnan,", 1))
    for command in (["resume", run, "-n", "2", "--no-trace", "-q"],
                    ["evaluate", run, "--starts", "2", "--out", tmp_path / "ev"]):
        line = exit_2_one_line(invoke(*command))
        assert "episodes.csv" in line, line


# -- a full disk at the first append of episodes.csv -----------------------------
def test_rows_past_the_episode_0_checkpoint_are_dropped_on_open(tmp_path):
    """A writer killed after its first append but before its checkpoint: the rows go."""
    cfg = load_experiment("thesis")
    with RunFolder.create_at(tmp_path / "run", cfg, command="x", learner=learner_for(cfg)):
        pass
    storage.append_text(tmp_path / "run" / "episodes.csv", "1,2,3\n",
                        header=EPISODES.csv_header + "\n")
    with RunFolder.open(tmp_path / "run", command="y") as run:
        assert run.learner.episodes_done == 0
    assert storage.count_episode_rows(tmp_path / "run") == 0


@pytest.mark.slow
def test_disk_full_at_the_first_append_of_episodes_csv(tmp_path):
    from test_faults_os import tmpfs

    with tmpfs(tmp_path / "disk", "3m") as disk:
        cfg = load_experiment("thesis")
        run_dir = disk / "run"
        with RunFolder.create_at(run_dir, cfg, command="x", learner=learner_for(cfg)):
            pass  # a run at its episode-0 checkpoint, no episodes.csv yet
        q0 = (run_dir / "qtable.npz").stat().st_size
        st = os.statvfs(disk)
        # room to rewrite the checkpoint, not for the rows of 8000 episodes (~570 kB)
        (disk / "filler").write_bytes(b"\0" * (st.f_bavail * st.f_frsize
                                               - (q0 // 4096 + 4) * 4096))
        res = cli("resume", run_dir, "-n", "8000", "--eval-every", "8000", "--no-trace", "-q",
                  cwd=tmp_path)
        line = one_error_line(res)
        assert "episodes.csv" in line and "No space left on device" in line
        csv = run_dir / "episodes.csv"
        assert not csv.exists() or csv.read_text().startswith(EPISODES.csv_header)
        info = json.loads((run_dir / "run.json").read_text())
        assert info["status"] == "failed" and "No space left" in info["error"]
        # the last checkpoint stands (episode 0, or a later one if a time-based checkpoint
        # came before the disk filled up: that depends on the machine's speed), with its rows
        done = info["episodes_done"]
        assert "lost_traces" not in info
        (disk / "filler").unlink()
        ok = cli("resume", run_dir, "-n", "5", "--json", "--no-trace", cwd=tmp_path)
        assert ok.returncode == 0, ok.stderr
        assert json.loads(ok.stdout)["episodes_done"] == done + 5
        assert storage.read_episodes(run_dir)["episode"].tolist() == list(range(1, done + 6))


class _FillTheDisk:
    """A sink whose trace fills the disk during the first chunk (before the first append
    of episodes.csv), and is lost with it."""

    def __init__(self, disk: Path, run_dir: Path):
        self.disk, self.path = disk, run_dir / "trace.mcap"

    def chunk(self, cfg, chunk):
        with (self.disk / "filler").open("wb") as f, contextlib.suppress(OSError):
            while True:
                f.write(b"\0" * 4096)
                f.flush()

    def close(self, status):
        pass


@pytest.mark.slow
def test_a_disk_filled_before_the_first_append_leaves_no_headless_csv(tmp_path):
    from test_faults_os import tmpfs

    with tmpfs(tmp_path / "disk", "3m") as disk:
        cfg = load_experiment("thesis")
        run_dir = disk / "run"
        learner = learner_for(cfg)
        with RunFolder.create_at(run_dir, cfg, command="x", learner=learner) as run, \
                pytest.raises(StorageError, match="episodes.csv.*No space left"):
            train_run(run, learner, 50, [_FillTheDisk(disk, run_dir)])
        assert not (run_dir / "episodes.csv").exists()  # never a file without its header
        info = json.loads((run_dir / "run.json").read_text())
        assert info["status"] == "failed" and "No space left" in info["error"]
        assert info["episodes_done"] == 0
        # still full: the next resume fails again, one line, and never exits 0
        line = one_error_line(cli("resume", run_dir, "-n", "5", "--no-trace", "-q",
                                  cwd=tmp_path))
        assert "No space left on device" in line
        assert not (run_dir / "episodes.csv").exists()
        (disk / "filler").unlink()
        ok = cli("resume", run_dir, "-n", "5", "--json", "--no-trace", cwd=tmp_path)
        assert ok.returncode == 0, ok.stderr
        info = json.loads((run_dir / "run.json").read_text())
        lost = info["lost_traces"][0]
        assert lost["file"] == "trace.mcap" and "failed" in lost["reason"]
        assert "killed" not in lost["reason"]
        assert storage.read_episodes(run_dir)["episode"].tolist() == [1, 2, 3, 4, 5]


# -- an evaluation on other starts or for another duration is named apart --------
def test_evaluate_on_other_starts_never_replaces_the_protocols_result(run):
    cfg = load_experiment(run / "config.yaml")
    assert invoke("evaluate", run).exit_code == 0
    protocol = (run / "eval" / "greedy" / "summary.json").read_bytes()
    assert json.loads(protocol)["n_starts"] == cfg.evaluation.starts
    short = cfg.evaluation.duration / 2
    for args, name in ((["--starts", 7], "greedy-starts7"),
                       (["--duration", short], f"greedy-{short:g}s"),
                       (["--starts", 7, "--duration", short], f"greedy-starts7-{short:g}s")):
        res = invoke("evaluate", run, *args, "--json")
        assert res.exit_code == 0, res.output
        assert (run / "eval" / name / "summary.json").exists(), sorted(
            p.name for p in (run / "eval").iterdir())
        assert (run / "eval" / "greedy" / "summary.json").read_bytes() == protocol
    assert json.loads((run / "eval" / "greedy-starts7" / "summary.json").read_text()
                      )["n_starts"] == 7
    # the experiment's own starts and duration, given explicitly, are the protocol's result
    assert invoke("evaluate", run, "--starts", cfg.evaluation.starts).exit_code == 0
    assert sorted(p.name for p in (run / "eval").iterdir()) == sorted(
        ["greedy", "greedy-starts7", f"greedy-{short:g}s", f"greedy-starts7-{short:g}s"])


# -- two runs of one experiment and seed started in the same second --------------
def test_two_runs_started_in_the_same_second_each_get_a_folder(tmp_path, monkeypatch):
    """The other run takes the name between this run's choice of it and its rename: this
    run goes on to the next name, its training kept, nothing hidden left behind."""
    cfg = load_experiment("thesis")
    monkeypatch.setattr(storage.time, "strftime", lambda fmt, *a: "20260101-000000")
    real_rename, raced = os.rename, []

    def rename(src, dst):
        if not raced and Path(src).name.startswith(".new."):
            raced.append(dst)  # the other process's run lands in dst first
            other = Path(dst)
            other.mkdir(exist_ok=True)
            (other / "run.json").write_text("{}")
        return real_rename(src, dst)

    monkeypatch.setattr(os, "rename", rename)
    with RunFolder.create(cfg, tmp_path / "runs", command="x",
                          learner=learner_for(cfg)) as run:
        assert run.path.name == "20260101-000000-s0-2"
    assert raced and Path(raced[0]).name == "20260101-000000-s0"
    assert (Path(raced[0]) / "run.json").read_text() == "{}"  # the other's, untouched
    assert json.loads((run.path / "run.json").read_text())["episodes_done"] == 0
    assert (run.path / "qtable.npz").exists()
    assert not [p.name for p in (tmp_path / "runs" / "thesis").iterdir()
                if p.name.startswith(".")]


@pytest.mark.slow
def test_concurrent_trains_of_one_seed_never_share_or_lose_a_folder(tmp_path):
    from clirun import spawn

    procs = [spawn("train", "thesis", "-n", "3", "--no-trace", "--json", "--runs-dir",
                   tmp_path / "runs", cwd=tmp_path) for _ in range(6)]
    dirs = []
    for p in procs:
        out, err = p.communicate(timeout=300)
        assert p.returncode == 0, err
        dirs.append(json.loads(out)["run_dir"])
    assert len(set(dirs)) == 6
    for d in dirs:
        assert json.loads((tmp_path / d / "run.json").read_text())["episodes_done"] == 3


def test_rows_past_the_checkpoint_may_be_torn_rows_before_it_may_not(run):
    path = run / "evaluations.csv"
    text = path.read_text()  # rows at episodes 10, 20, 30; the checkpoint is at 30
    path.write_text(text + "40,1,1.0,0.5,0.1,0.9,1,5\n45,2,1.")  # a killed writer's rows
    with RunFolder.open(run, command="y"):
        pass
    assert path.read_text() == text
    assert evaluations.read_evaluations(run, 20)["episode"].tolist() == [10, 20]
    path.write_text(text.replace("\n20,", "\nxx,", 1))  # corrupt inside the checkpoint
    with pytest.raises(CheckpointError, match="row 3"):
        evaluations.truncate_evaluations(run, 30)


def test_a_trace_is_never_written_through_a_link_planted_at_its_temporary(run, tmp_path):
    from forcerl_cli.io.mcap_writer import TraceWriter

    victim = tmp_path / "victim.txt"
    victim.write_text("precious\n")
    tmp = run / f".train.mcap.pid{os.getpid()}.tmp"
    tmp.symlink_to(victim)
    w = TraceWriter(run / "train.mcap")
    w.abort()
    assert victim.read_text() == "precious\n"
