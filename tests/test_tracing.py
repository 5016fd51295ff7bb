"""MCAP traces and Rerun recordings in tmp_path on tiny budgets."""

import json
import shutil
import signal
import subprocess
import sys

import numpy as np
import pytest
from typer.testing import CliRunner

from forcerl_cli import load_experiment
from forcerl_cli.cli.main import app
from forcerl_cli.errors import TraceError
from forcerl_cli.io import mcap_reader, mcap_writer, trace_schemas, trace_sinks
from forcerl_cli.learners.tabular import TabularLearner
from forcerl_cli.rl.learning import AgentState
from forcerl_cli.runs.training import StepSink, train_new
from forcerl_cli.sim import layouts as lay

runner = CliRunner()


class Keep:
    """A sink that keeps every chunk, to compare the trace with what the run computed."""

    def __init__(self):
        self.chunks = []

    def chunk(self, cfg, chunk, agent):
        self.chunks.append(chunk)

    def close(self, status):
        pass


@pytest.fixture
def cfg(tiny):
    return load_experiment(tiny)


def train_traced(cfg, run_dir, n=20, spec="1,last"):
    run_dir.mkdir(exist_ok=True)
    agent = AgentState.new(cfg)
    keep = Keep()
    sink = trace_sinks.McapSink(run_dir, cfg, agent.episodes_done, n, spec)
    train_new(run_dir, cfg, n, [StepSink(keep), StepSink(sink)],
              learner=TabularLearner(cfg, agent))
    return keep, sink.path


def test_round_trip_counts_values_and_crcs(cfg, tmp_path):
    from mcap.reader import make_reader

    keep, path = train_traced(cfg, tmp_path / "run")
    log = np.concatenate([c.step_log for c in keep.chunks])
    eps = {k: np.concatenate([c.episodes[k] for c in keep.chunks]) for k in keep.chunks[0].episodes}
    tr = mcap_reader.read_trace(path)
    assert set(tr.topics) == {"/train/step", "/train/episode", "/train/sim"}
    assert tr.count("/train/step") == len(log) == eps["steps"].sum()
    assert tr.count("/train/episode") == 20
    st = tr.topics["/train/step"]
    for name, col in (("reward", lay.L_REWARD), ("q_value", lay.L_QVALUE),
                      ("x", lay.L_X), ("y", lay.L_Y), ("q1", lay.L_Q1)):
        np.testing.assert_array_equal(st[name], log[:, col])
    np.testing.assert_array_equal(st["action"], log[:, lay.L_ACTION])
    np.testing.assert_array_equal(st["episode"], log[:, lay.L_EPISODE] + 1)
    np.testing.assert_array_equal(st["sequence"], np.arange(len(log)))
    ep = tr.topics["/train/episode"]
    for name in ("episode", "mean_reward", "filtered", "filtered_heavy", "epsilon", "steps"):
        np.testing.assert_array_equal(ep[name], eps[name])
    # 1 ms samples of episodes 1 and 20 (last), one per substep
    nsub = cfg.simulation.substeps_per_step
    sim = tr.topics["/train/sim"]
    assert sorted(set(sim["run"].tolist())) == [1, 20]
    assert len(sim["run"]) == nsub * (eps["steps"][0] + eps["steps"][-1])
    assert tr.config() == cfg
    # the official reader with CRC checks agrees, message by message
    counts = {}
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        for _, channel, message in reader.iter_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            if channel.topic == "/train/step" and message.sequence == 3:
                msg = trace_schemas.message_class("TrainStep").FromString(message.data)
                assert msg.reward == log[3, lay.L_REWARD]
        stats = reader.get_summary().statistics
    assert counts == {t: tr.count(t) for t in tr.topics}
    assert stats.message_count == sum(counts.values())
    md = mcap_reader.read_trace(path).metadata
    assert md["forcerl.run"]["kind"] == "train" and md["forcerl.session"]["status"] == "completed"
    assert md["forcerl.config"]["learning.alpha"] == repr(cfg.learning.alpha)


def test_rebuilt_simulation_matches_step_log(thesis):
    agent = AgentState.new(thesis)
    from forcerl_cli.rl.learning import train

    chunk = next(train(thesis, agent, 3))
    log = chunk.step_log
    first = 0
    nsub = thesis.simulation.substeps_per_step
    for steps in chunk.episodes["steps"]:
        rows = log[first:first + steps]
        rec, st = trace_sinks.rebuild_episode(thesis, rows)
        assert len(rec) == steps * nsub
        # x, y at each step's end = the start of the next step's first substep
        np.testing.assert_array_equal(rec[nsub::nsub, lay.R_X], rows[:-1, lay.L_X])
        np.testing.assert_array_equal(rec[nsub::nsub, lay.R_Y], rows[:-1, lay.L_Y])
        np.testing.assert_array_equal(rec[::nsub, lay.R_Q1], rows[:, lay.L_Q1])
        x_end = thesis.arm.l1 * np.cos(st[0]) + thesis.arm.l2 * np.cos(st[0] + st[1])
        np.testing.assert_allclose(x_end, rows[-1, lay.L_X], rtol=0, atol=1e-12)
        first += steps


def test_corrupt_and_truncated_traces_are_refused(cfg, tmp_path, monkeypatch):
    _, path = train_traced(cfg, tmp_path / "run")
    data = bytearray(path.read_bytes())
    bad = tmp_path / "bad.mcap"
    i = data.index(b"zstd") + 40  # inside the first chunk's compressed records
    data[i] ^= 0xFF
    bad.write_bytes(bytes(data))
    with pytest.raises(TraceError, match="corrupt or truncated"):
        mcap_reader.read_trace(bad)
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(path.read_bytes()[: len(data) // 2])
    with pytest.raises(TraceError, match="corrupt or truncated"):
        mcap_reader.read_trace(cut)
    monkeypatch.chdir(tmp_path)
    for f in (bad, cut):
        result = runner.invoke(app, ["replay", str(f)])
        assert result.exit_code == 2
        assert result.output.count("\n") == 1 and "corrupt or truncated" in result.output
    not_forcerl = tmp_path / "x.mcap"
    not_forcerl.write_bytes(b"hello")
    assert runner.invoke(app, ["replay", str(not_forcerl)]).exit_code == 2


def test_replay_takes_a_folder_with_one_trace(cfg, tmp_path, monkeypatch):
    monkeypatch.setenv("RERUN", "off")
    _, path = train_traced(cfg, tmp_path / "run")
    result = runner.invoke(app, ["replay", str(path.parent)])
    assert result.exit_code == 0, result.output
    assert result.output.startswith(f"{path}: valid train trace")
    (path.parent / "train.2.mcap").write_bytes(path.read_bytes())  # the same session again
    result = runner.invoke(app, ["replay", str(path.parent)])
    assert result.exit_code == 2 and result.output.startswith(f"error: {path.parent}")
    assert "its episodes start at 1, but an earlier session reached episode" in result.output
    (path.parent / "train.2.mcap").rename(path.parent / "eval.mcap")
    result = runner.invoke(app, ["replay", str(path.parent)])
    assert result.exit_code == 2 and result.output == (
        f"error: {path.parent}: a folder with 2 traces (eval.mcap, train.mcap); give one "
        "of them\n")
    empty = tmp_path / "empty"
    empty.mkdir()
    result = runner.invoke(app, ["replay", str(empty)])
    assert result.exit_code == 2 and "a folder without a trace" in result.output


def test_killed_writer_leaves_no_trace(tmp_path):
    """A writer process killed (SIGKILL) mid-file leaves only its hidden temporary file,
    which the next session in that folder deletes."""
    code = (
        "import sys, time\n"
        "import numpy as np\n"
        "from forcerl_cli.sim import layouts as lay\n"
        "from forcerl_cli.io.mcap_writer import TraceWriter\n"
        "w = TraceWriter(sys.argv[1], {'forcerl.run': {'kind': 'train'}}, chunk_size=1 << 12)\n"
        "cols = {k: np.zeros(5000) for k in lay.EPISODE_COLUMNS}\n"
        "w.write_rows('/train/episode', cols, np.arange(5000))\n"
        "print('written', flush=True)\n"
        "time.sleep(60)\n"
    )
    proc = subprocess.Popen([sys.executable, "-c", code, str(tmp_path / "train.mcap")],
                            stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "written"
        proc.send_signal(signal.SIGKILL)
    finally:
        proc.kill()
        proc.wait(timeout=30)
    assert proc.returncode == -signal.SIGKILL
    assert not (tmp_path / "train.mcap").exists()
    (tmp,) = tmp_path.glob(".train*.tmp")  # chunks reached the disk under the hidden name
    assert tmp.stat().st_size > 0
    live = mcap_writer.TraceWriter(tmp_path / "train.mcap", {"forcerl.run": {"kind": "train"}})
    assert trace_sinks.next_trace_path(tmp_path).name == "train.mcap"
    assert not tmp.exists() and live.tmp.exists()  # the killed one's goes, a live one's stays
    live.abort()
    assert not list(tmp_path.glob(".train*.tmp"))


def test_cli_train_resume_second_file_and_eval_trace(tiny, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    out = runner.invoke(app, ["train", str(tiny), "--json", "--trace-episodes", "2"])
    assert out.exit_code == 0, out.output
    run_dir = tmp_path / json.loads(out.stdout)["run_dir"]
    out = runner.invoke(app, ["resume", str(run_dir), "-n", "5", "--json"])
    assert out.exit_code == 0, out.output
    assert [p.name for p in trace_sinks.trace_files(run_dir)] == ["train.mcap", "train.2.mcap"]
    a, b = (mcap_reader.read_trace(p) for p in trace_sinks.trace_files(run_dir))
    assert a.count("/train/episode") == 20 and b.count("/train/episode") == 5
    assert b.topics["/train/step"]["sequence"][0] == a.topics["/train/step"]["sequence"][-1] + 1
    assert b.metadata["forcerl.run"]["first_episode"] == "21"
    assert b.topics["/train/episode"]["episode"][0] == 21
    out = runner.invoke(app, ["evaluate", str(run_dir), "--starts", "3", "--trace", "0,2"])
    assert out.exit_code == 0, out.output
    ev = mcap_reader.read_trace(run_dir / "eval" / "greedy-starts3" / "eval.mcap")
    assert ev.kind == "eval" and ev.count("/eval/run") == 3
    n = round(load_experiment(tiny).evaluation.duration / load_experiment(tiny).simulation.dt)
    assert ev.count("/eval/sim") == 2 * n
    assert sorted(set(ev.topics["/eval/sim"]["run"].tolist())) == [0, 2]
    bad = runner.invoke(app, ["train", str(tiny), "--trace-episodes", "0,x"])
    assert bad.exit_code == 2


@pytest.mark.skipif(shutil.which("rerun") is None, reason="the rerun binary is not installed")
@pytest.mark.slow
def test_rerun_recording_verified_and_row_counts(tiny, tmp_path, monkeypatch):
    from rerun.chunk import RrdReader

    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("RERUN", "on")
    rrd = tmp_path / "live.rrd"
    out = runner.invoke(app, ["train", str(tiny), "--json", "--rerun-save", str(rrd)])
    assert out.exit_code == 0, out.output
    run_dir = tmp_path / json.loads(out.stdout)["run_dir"]
    tr = mcap_reader.read_trace(run_dir / "train.mcap")
    replayed = tmp_path / "replay.rrd"
    out = runner.invoke(app, ["replay", str(run_dir / "train.mcap"), "--rrd", str(replayed)])
    assert out.exit_code == 0, out.output
    for f in (rrd, replayed):
        v = subprocess.run(["rerun", "rrd", "verify", str(f)], capture_output=True, text=True)
        assert v.returncode == 0, v.stderr
        rows: dict[str, int] = {}
        for ch in RrdReader(str(f)).stream().to_chunks():
            rows[ch.entity_path] = rows.get(ch.entity_path, 0) + ch.num_rows
        n_steps, n_eps = tr.count("/train/step"), tr.count("/train/episode")
        assert rows["/train/epsilon"] == n_eps
        assert rows["/train/curves/mean_reward"] == n_eps + 1  # + the static series style
        assert rows["/world/arm/links"] >= n_steps + 1
        assert rows["/world/wall"] == 1


def test_no_viewer_means_a_file_at_once(tmp_path, monkeypatch):
    pytest.importorskip("rerun")
    import socket

    from forcerl_cli.viz import rerun_log as viz

    monkeypatch.setenv("RERUN", "on")
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]  # closed again: nothing listens there
    said = []
    rec = viz.open_recording("train", live=True, port=port, fallback=tmp_path / "f.rrd",
                             say=said.append)
    rec.flush()
    rec.disconnect()
    assert said and "no viewer listening" in said[0] and (tmp_path / "f.rrd").exists()


def _rrd_rows(path) -> dict[str, int]:
    from rerun.chunk import RrdReader

    v = subprocess.run(["rerun", "rrd", "verify", str(path)], capture_output=True, text=True)
    assert v.returncode == 0, v.stderr
    rows: dict[str, int] = {}
    for ch in RrdReader(str(path)).stream().to_chunks():
        rows[ch.entity_path] = rows.get(ch.entity_path, 0) + ch.num_rows
    return rows


@pytest.mark.skipif(shutil.which("rerun") is None, reason="the rerun binary is not installed")
def test_child_process_recording_equals_in_process(cfg, tmp_path, monkeypatch):
    """The same chunks through viz_process and through an in-process RerunSink: the child's
    .rrd is complete (verified) and has the same rows per entity."""
    from forcerl_cli.viz import rerun_log as viz
    from forcerl_cli.viz.rerun_process import RerunProcess

    monkeypatch.setenv("RERUN", "on")
    child_rrd, local_rrd = tmp_path / "child.rrd", tmp_path / "local.rrd"
    proc = RerunProcess.start()
    proc.open("train", cfg, viz.plan_sinks(save=child_rrd))
    local = viz.RerunSink(cfg, viz.open_recording("train", save=local_rrd))
    train_new(tmp_path / "run", cfg, 20, [StepSink(proc), StepSink(local)])
    assert not proc._process.is_alive() and proc._process.exitcode == 0
    child, ref = _rrd_rows(child_rrd), _rrd_rows(local_rrd)
    assert child == ref
    assert child["/train/epsilon"] == 20 and child["/world/wall"] == 1


@pytest.mark.slow
def test_cli_train_and_resume_record_in_a_child_without_importing_rerun(tiny, tmp_path):
    pytest.importorskip("rerun")
    import os
    import sys

    code = (
        "import json, sys\n"
        "from forcerl_cli.cli.main import app\n"
        "args = sys.argv[1:]\n"
        "app(args, standalone_mode=False)\n"
        "assert 'rerun' not in sys.modules, 'rerun imported in the parent'\n"
    )
    env = os.environ | {"RERUN": "on"}
    out = subprocess.run([sys.executable, "-c", code, "train", str(tiny), "--json",
                          "--runs-dir", str(tmp_path / "runs"), "--rerun-save",
                          str(tmp_path / "a.rrd")], capture_output=True, text=True, env=env,
                         cwd=tmp_path, timeout=120)
    assert out.returncode == 0, out.stderr
    run_dir = json.loads(out.stdout)["run_dir"]
    out = subprocess.run([sys.executable, "-c", code, "resume", run_dir, "-n", "5", "--json",
                          "--rerun-save", str(tmp_path / "b.rrd")], capture_output=True,
                         text=True, env=env, cwd=tmp_path, timeout=120)
    assert out.returncode == 0, out.stderr
    if shutil.which("rerun") is not None:
        assert _rrd_rows(tmp_path / "a.rrd")["/train/epsilon"] == 20
        assert _rrd_rows(tmp_path / "b.rrd")["/train/epsilon"] == 5


def test_dead_child_is_reported_in_one_line_without_a_hang(cfg, tmp_path, monkeypatch):
    from forcerl_cli.rl.learning import train
    from forcerl_cli.viz import rerun_log as viz
    from forcerl_cli.viz.rerun_process import RerunProcess

    monkeypatch.setenv("RERUN", "on")
    said: list[str] = []
    proc = RerunProcess.start(say=said.append)
    proc.open("train", cfg, viz.plan_sinks(save=tmp_path / "x.rrd"))
    proc._process.kill()
    proc._process.join(10)
    agent = AgentState.new(cfg)
    for chunk in train(cfg, agent, 5):
        proc.chunk(cfg, chunk, agent)
    proc.close("completed")  # returns: the dead child does not hang the training loop
    assert said == []  # the command says it once, as its error (recording_kept)
    assert proc.lost is not None and "recording process died" in proc.lost
    assert str(tmp_path / "x.rrd") in proc.lost


def test_rerun_off_starts_no_child(tiny, tmp_path, monkeypatch):
    from forcerl_cli.viz import rerun_process as viz_process

    def refuse(*a, **k):
        raise AssertionError("a child process was started")

    monkeypatch.setattr(viz_process.RerunProcess, "start", classmethod(refuse))
    monkeypatch.setenv("RERUN", "off")
    monkeypatch.chdir(tmp_path)
    out = runner.invoke(app, ["train", str(tiny), "--json", "--rerun-save", "x.rrd"])
    assert out.exit_code == 0, out.output
    assert "RERUN=off" in out.stderr and not (tmp_path / "x.rrd").exists()


def test_a_recording_that_cannot_be_written_is_refused_before_the_run(tiny, tmp_path,
                                                                      monkeypatch):
    monkeypatch.setenv("RERUN", "on")
    monkeypatch.chdir(tmp_path)
    (tmp_path / "out").mkdir()
    out = runner.invoke(app, ["train", str(tiny), "--rerun-save", "out"])
    assert out.exit_code == 2
    assert out.output == "error: out: cannot record: it is a folder; give a file.rrd\n"
    assert not (tmp_path / "runs").exists()  # nothing was started
    _, trace = train_traced(load_experiment(tiny), tmp_path / "run")
    out = runner.invoke(app, ["replay", str(trace), "--rrd", "out"])
    assert out.exit_code == 2 and out.output.startswith("error: out: cannot record")


@pytest.mark.skipif(shutil.which("rerun") is None, reason="the rerun binary is not installed")
def test_replay_of_a_resumed_run_is_one_recording_whose_timelines_continue(tiny, tmp_path,
                                                                           monkeypatch):
    monkeypatch.setenv("RERUN", "on")
    monkeypatch.chdir(tmp_path)
    out = runner.invoke(app, ["train", str(tiny), "--json", "-n", "12"])
    assert out.exit_code == 0, out.output
    run_dir = tmp_path / json.loads(out.stdout)["run_dir"]
    for n in (5, 7):
        assert runner.invoke(app, ["resume", str(run_dir), "-n", str(n), "-q"]).exit_code == 0
    sessions = [mcap_reader.read_trace(run_dir / f)
                for f in ("train.mcap", "train.2.mcap", "train.3.mcap")]
    out = runner.invoke(app, ["replay", str(run_dir), "--rrd", "all.rrd"])
    assert out.exit_code == 0, out.output
    assert "3 training sessions (train.mcap, train.2.mcap, train.3.mcap)" in out.stdout
    rows = _rrd_rows(tmp_path / "all.rrd")
    assert rows["/train/epsilon"] == 24 == sum(t.count("/train/episode") for t in sessions)
    assert rows["/world/wall"] == 1  # one recording, not three
    from rerun.chunk import RrdReader

    episodes = sorted(int(v) for ch in RrdReader("all.rrd").stream().to_chunks()
                      if ch.entity_path == "/train/epsilon"
                      for v in ch.to_record_batch().column("episode").to_pylist())
    assert episodes == list(range(1, 25))  # the episode timeline runs on across the resumes


@pytest.mark.slow
@pytest.mark.slow
def test_a_recording_lost_mid_run_exits_2_naming_it_and_the_run_is_kept(tiny, tmp_path):
    """The recording process killed while the run trains: the run completes and is saved,
    and the command exits 2 saying which recording is incomplete (never exit 0)."""
    pytest.importorskip("rerun")
    psutil = pytest.importorskip("psutil")
    import os

    from clirun import wait_for

    env = dict(os.environ, RERUN="on")
    proc = subprocess.Popen([sys.executable, "-m", "forcerl_cli", "train", str(tiny), "-n",
                             "400000", "--checkpoint-seconds", "0", "--no-trace",
                             "--rerun-save", "t.rrd"], cwd=tmp_path, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        def recorder() -> list:  # the spawned child that records (not the resource tracker)
            out = []
            for c in psutil.Process(proc.pid).children():
                try:
                    if "spawn_main" in " ".join(c.cmdline()):
                        out.append(c)
                except psutil.Error:
                    pass
            return out
        wait_for(lambda: any(tmp_path.glob("runs/*/*/episodes.csv")), proc)
        killed = recorder()
        assert len(killed) == 1
        killed[0].kill()
        psutil.wait_procs(killed, timeout=30)
        proc.send_signal(signal.SIGINT)  # stop the (long) run: it saves a checkpoint
        out, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 2, (out, err)
    last = err.strip().splitlines()[-1]
    assert last.startswith("error: rerun: the recording process died") and "t.rrd is " \
        "incomplete" in last and "the run is saved" in last, err
    assert "interrupted: " in out  # the run's own summary came first
    run_dir = next(tmp_path.glob("runs/*/*"))
    assert json.loads((run_dir / "run.json").read_text())["status"] == "interrupted"


@pytest.mark.slow
def test_a_recording_that_fails_to_open_stops_the_command_before_training(tiny, tmp_path):
    """/dev/full accepts the open but no write: one line, exit 2, and nothing trained."""
    pytest.importorskip("rerun")
    import os

    if not os.path.exists("/dev/full"):
        pytest.skip("no /dev/full on this system")
    env = dict(os.environ, RERUN="on")
    res = subprocess.run([sys.executable, "-m", "forcerl_cli", "train", str(tiny), "-q",
                          "--rerun-save", "/dev/full"], cwd=tmp_path, env=env,
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 2, res
    lines = res.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: rerun: /dev/full: cannot "
                                                   "record"), res.stderr
    assert "No space left on device" in lines[0] and res.stdout == ""
    run_dir = next(tmp_path.glob("runs/*/*"))
    assert json.loads((run_dir / "run.json").read_text())["episodes_done"] == 0
