"""``forcerl watch RUN``: a run's greedy episodes into Rerun, the same as ``forcerl evaluate``'s,
paced for a live viewer, written at once into a file, and one-line errors."""

import csv
import json
import os
import shutil
import signal
import socket
import subprocess
from pathlib import Path

import numpy as np
import pytest
from clirun import invoke

from forcerl_cli import load_experiment
from forcerl_cli.sim import layouts as lay

pytest.importorskip("rerun")
needs_rerun_exe = pytest.mark.skipif(shutil.which("rerun") is None,
                                     reason="the rerun executable is not installed")

DURATION = 1.5  # s: short episodes keep the recordings small


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """A tiny tabular run of ``fast``."""
    tmp = tmp_path_factory.mktemp("watch")
    res = invoke("train", "fast", "-n", 60, "--json", "--runs-dir", tmp / "runs")
    assert res.exit_code == 0, res.output
    return Path(json.loads(res.stdout)["run_dir"])


@pytest.fixture
def rerun_on(monkeypatch, tmp_path):
    monkeypatch.setenv("RERUN", "on")
    monkeypatch.chdir(tmp_path)


def rrd_rows(path):
    """Rows per entity of a recording that ``rerun rrd verify`` accepts (asserted)."""
    from rerun.chunk import RrdReader

    v = subprocess.run(["rerun", "rrd", "verify", str(path)], capture_output=True, text=True)
    assert v.returncode == 0, v.stderr
    rows = {}
    for ch in RrdReader(str(path)).stream().to_chunks():
        rows[ch.entity_path] = rows.get(ch.entity_path, 0) + ch.num_rows
    return rows


def episode_lines(stdout):
    return [line for line in stdout.splitlines() if line.startswith("episode ")]


def closed_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]  # closed again: nothing listens there


@needs_rerun_exe
def test_watch_writes_the_evaluations_episodes_into_a_verified_file(run, rerun_on, tmp_path):
    res = invoke("watch", run, "--rrd", "x.rrd", "-n", 2, "--duration", DURATION)
    assert res.exit_code == 0, res.output
    assert res.stderr == ""  # a file only: nothing to say, no pacing
    lines = episode_lines(res.stdout)
    assert len(lines) == 2 and "-> x.rrd" in res.stdout.splitlines()[-1]
    rows = rrd_rows(tmp_path / "x.rrd")
    n = round(DURATION / 0.001)  # one sample per 1 ms substep
    for r in ("run_000", "run_001"):
        assert rows[f"/eval/x/{r}"] == rows[f"/eval/force/{r}"] == n
        assert rows[f"/world/eval/{r}/path"] >= 1
    assert rows["/world/wall"] == 1 and rows["/world/arm/links"] >= 2 * n // 10
    assert rows["/world/command"] == 2 * n // 10 + 1  # every 10 ms, + its static style
    assert rows["/log"] == 4  # each episode's start and outcome
    # the same episodes as forcerl evaluate's first two starts
    ev = invoke("evaluate", run, "--starts", 2, "--duration", DURATION, "--name", "ref")
    assert ev.exit_code == 0, ev.output
    with open(run / "eval" / "ref" / "starts.csv") as f:
        starts = list(csv.DictReader(f))
    for line, row in zip(lines, starts, strict=True):
        assert f"start ({float(row['q1_rad']):.3f}, {float(row['q2_rad']):.3f}) rad" in line
        assert f"peak force {float(row['peak_force_n']):.1f} N" in line
        assert ("success at" in line) == (row["outcome"] == "success")


@needs_rerun_exe
def test_without_a_viewer_one_line_and_a_file_in_the_run_folder(run, rerun_on):
    port = closed_port()
    res = invoke("watch", run, "--start", "1,1", "--duration", 0.2, "--port", port)
    assert res.exit_code == 0, res.output
    said = res.stderr.strip().splitlines()
    assert len(said) == 1 and f"no viewer listening on 127.0.0.1:{port}" in said[0]
    made = sorted(run.glob("watch*.rrd"))
    assert made and str(made[-1]) in said[0] and str(made[-1]) in res.stdout
    assert rrd_rows(made[-1])["/eval/x/run_000"] == 200


@needs_rerun_exe
def test_watch_streams_to_a_listening_viewer(run, rerun_on, tmp_path):
    """A Rerun relay stands for the viewer: the stream goes there, no file, nothing said."""
    from clirun import wait_for

    from forcerl_cli.viz.rerun_log import viewer_listening

    port = closed_port()
    before = set(run.glob("watch*.rrd"))
    relay = subprocess.Popen(["rerun", "--serve-relay", "--port", str(port)],
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                             start_new_session=True)  # the launcher and the relay it starts
    try:
        wait_for(lambda: viewer_listening(port), relay, timeout=30)
        res = invoke("watch", run, "--start", "1,1", "--duration", 0.1, "--port", port)
    finally:
        os.killpg(relay.pid, signal.SIGTERM)  # both: the relay would outlive its launcher
        relay.wait(timeout=10)
    assert res.exit_code == 0, res.output
    assert res.stderr == "" and "-> a live viewer (" in res.stdout
    assert set(run.glob("watch*.rrd")) == before  # no fallback file


def test_pacing_follows_the_simulated_time(run, tmp_path, monkeypatch):
    """At ``speed`` x real time the episode is sent in chunks, each when its simulated time
    has come (a clock that only the pacing advances); ``speed`` 0 never waits."""
    from forcerl_cli.viz import rerun_log as viz
    from forcerl_cli.viz import watch as w

    monkeypatch.setenv("RERUN", "on")
    greedy = w.load_greedy(run)
    starts = np.array([[1.0, 1.0]])
    for speed in (2.0, 0.0):
        now, slept = [0.0], []

        def sleep(s, now=now, slept=slept):
            slept.append(s)
            now[0] += s

        rec = viz.open_recording("eval", save=tmp_path / f"p{speed}.rrd")
        show = w.RerunEpisodes(rec, greedy.cfg, speed, sleep=sleep, clock=lambda now=now: now[0])
        w.play(greedy, starts, 1.0, show)
        rec.flush()
        if speed:
            chunks = round(1.0 / w.CHUNK_S)
            assert len(slept) == chunks
            assert sum(slept) == pytest.approx(1.0 / speed)
        else:
            assert slept == []
        assert show.shown == 1


def test_sb3_records_replay_the_models_episode(tmp_path):
    """An SB3 model's episode is rebuilt from its actions: the record's forces are those the
    evaluation through the env measured."""
    from forcerl_cli.viz import watch as w

    cfg = load_experiment("fast")
    seen = []

    def show(sr, record):
        seen.append((sr, record))

    class Pusher:  # the protocol's constant +x, asked as SB3 is: predict(obs, deterministic)
        def predict(self, obs, deterministic=True):
            return np.array(cfg.control.n_actions // 2), None

    greedy = w.Greedy(cfg, "dqn", tmp_path, info={}, model=Pusher())
    w.play(greedy, np.array([[1.0, 1.0], [0.5, -1.0]]), 2.0, show)
    assert [sr.index for sr, _ in seen] == [0, 1]
    for sr, record in seen:
        force = np.hypot(record[:, lay.R_FX], record[:, lay.R_FY])
        assert len(record) == 2000
        assert float(force.max()) == pytest.approx(sr.peak_force_n)
        assert float(force[-1]) == pytest.approx(sr.final_force_n)
    assert seen[0][0].outcome == "success"


def one_error(res, needle):
    lines = res.stderr.strip().splitlines()
    assert res.exit_code == 2, res.output
    assert len(lines) == 1 and lines[0].startswith("error: ") and needle in lines[0], lines
    assert "Traceback" not in res.output


def test_user_errors_are_one_line_and_leave_no_file(run, rerun_on, tmp_path):
    one_error(invoke("watch", tmp_path / "nope", "--rrd", "x.rrd"), "no such run folder")
    one_error(invoke("watch", run, "--start", "1,x", "--rrd", "x.rrd"), "two angles")
    one_error(invoke("watch", run, "--start", "0,0", "--rrd", "x.rrd"), "inside")
    one_error(invoke("watch", run, "--start", "1,1", "--starts", 2), "without --starts")
    one_error(invoke("watch", run / "config.yaml"), "not a run folder")
    one_error(invoke("watch", run, "--starts", 0), "--starts")
    one_error(invoke("watch", run, "--speed", -1), "--speed")
    (tmp_path / "d.rrd").mkdir()
    one_error(invoke("watch", run, "--rrd", "d.rrd"), "it is a folder")
    assert not (tmp_path / "x.rrd").exists()
    group = tmp_path / "group"
    group.mkdir()
    (group / "group.json").write_text("{}")
    one_error(invoke("watch", group), "a seed group")


def test_rerun_off_is_refused(run, monkeypatch):
    monkeypatch.setenv("RERUN", "off")
    one_error(invoke("watch", run), "RERUN=off")


@pytest.mark.slow  # torch's import and a DQN run: 5-15 s
@needs_rerun_exe
def test_watch_an_sb3_run(tmp_path, rerun_on):
    pytest.importorskip("stable_baselines3")
    res = invoke("train", "fast", "learning.algorithm=dqn", "sb3.learning_starts=20",
                 "sb3.buffer_size=2000", "-n", 20, "--eval-every", -1, "--json",
                 "--runs-dir", tmp_path / "runs")
    assert res.exit_code == 0, res.output
    sb3_run = Path(json.loads(res.stdout)["run_dir"])
    res = invoke("watch", sb3_run, "--start", "1,1", "--duration", DURATION, "--rrd", "s.rrd")
    assert res.exit_code == 0, res.output
    assert "(dqn)" in res.stdout and len(episode_lines(res.stdout)) == 1
    assert rrd_rows(tmp_path / "s.rrd")["/eval/x/run_000"] == round(DURATION / 0.001)
    ev = invoke("evaluate", sb3_run, "--start", "1,1", "--duration", DURATION, "--json")
    assert ev.exit_code == 0, ev.output
    peak = json.loads(ev.stdout)["median_peak_force_n"]
    assert f"peak force {peak:.1f} N" in episode_lines(res.stdout)[0]
