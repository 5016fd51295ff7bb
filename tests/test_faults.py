"""Fault suite: one writer per run, signals and kills at any moment, seed groups and studies
stopped as a whole, workers that never outlive their leader.

Every command runs as a real ``python -m forcerl_cli`` process (signals, locks and exit
statuses are the operating system's).  Run it alone with ``python -m pytest
tests/test_faults*.py``; the longer cases are marked slow.
"""

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from clirun import cli, one_error_line, spawn, wait_for

from forcerl_cli.io.lock import pid_alive
from forcerl_cli.io.storage import count_episode_rows, read_episodes
from forcerl_cli.learners.qtable import load_run
from forcerl_cli.runs.workers import alive_children

LONG = ["recommended", "episodes.count=100000000", "--quiet", "--no-trace"]


def run_folder(root: Path) -> Path:
    return next(root.glob("runs/*/[!.]*-s*"))


def episodes_after_checkpoint(run: Path) -> int:
    return json.loads((run / "run.json").read_text())["episodes_done"]


def assert_consistent(run: Path) -> int:
    """The checkpoint loads, and episodes.csv holds every checkpointed episode once."""
    cfg, agent, info = load_run(run)
    rows = read_episodes(run)["episode"]
    assert len(rows) >= agent.episodes_done
    assert np.array_equal(rows[: agent.episodes_done], np.arange(1, agent.episodes_done + 1))
    return agent.episodes_done


@pytest.mark.slow
def test_second_writer_is_refused_at_once_naming_the_holder(tmp_path):
    train = spawn("train", *LONG, cwd=tmp_path)
    wait_for(lambda: list(tmp_path.glob("runs/*/[!.]*/run.json")), train)
    run = run_folder(tmp_path)
    wait_for(lambda: episodes_after_checkpoint(run) >= 0, train)
    for cmd in (["resume", run, "-n", "5", "--no-trace"], ["addrun", run, "-n", "5"]):
        t0 = time.monotonic()
        line = one_error_line(cli(*cmd, cwd=tmp_path))
        assert f"process {train.pid}" in line and "train recommended" in line
        assert time.monotonic() - t0 < 60  # refused, not queued behind the writer
    # a reader meanwhile gets a consistent snapshot and says which episodes it used
    ev = cli("evaluate", run, "--starts", "3", "--name", "during", cwd=tmp_path)
    assert ev.returncode == 0, ev.stderr
    summary = json.loads((run / "eval" / "during" / "summary.json").read_text())
    assert f"Q-table of episode {summary['episodes_done']}" in ev.stdout
    train.send_signal(signal.SIGINT)
    train.communicate(timeout=60)
    assert train.returncode == 0
    done = assert_consistent(run)
    again = cli("resume", run, "-n", "4", "--json", "--no-trace", cwd=tmp_path)
    assert again.returncode == 0, again.stderr
    assert json.loads(again.stdout)["episodes_done"] == done + 4
    assert count_episode_rows(run) == done + 4  # no episode twice
    assert not (run / ".lock").read_text()  # released: no stale holder recorded


@pytest.mark.slow
def test_two_resumes_at_once_one_wins(tmp_path):
    res = cli("train", "recommended", "-n", "20", "--json", "--no-trace", cwd=tmp_path)
    run = Path(tmp_path / json.loads(res.stdout)["run_dir"])
    first = spawn("resume", run, "-n", "100000000", "--no-trace", "-q", cwd=tmp_path)
    wait_for(lambda: (run / ".lock").read_text().startswith(str(first.pid)), first)
    line = one_error_line(cli("resume", run, "-n", "2000", "--no-trace", cwd=tmp_path))
    assert str(first.pid) in line
    first.send_signal(signal.SIGTERM)  # TERM behaves as Ctrl-C
    out, err = first.communicate(timeout=60)
    assert first.returncode == 0, err
    assert "interrupted" in out
    info = json.loads((run / "run.json").read_text())
    assert info["status"] == "interrupted"
    assert assert_consistent(run) == info["episodes_done"] > 20


@pytest.mark.slow
def test_a_dead_holders_lock_is_taken_over(tmp_path):
    res = cli("train", "recommended", "-n", "10", "--json", "--no-trace", cwd=tmp_path)
    run = Path(tmp_path / json.loads(res.stdout)["run_dir"])
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True).stdout.strip()
    assert not pid_alive(int(dead))
    (run / ".lock").write_text(f"{dead}\nforcerl resume {run}\n")  # left by a killed writer
    stale = run / f".qtable.npz.pid{dead}.abcdefgh.tmp"
    stale.write_bytes(b"half a checkpoint")
    ok = cli("resume", run, "-n", "3", "--json", "--no-trace", cwd=tmp_path)
    assert ok.returncode == 0, ok.stderr
    assert json.loads(ok.stdout)["episodes_done"] == 13
    assert not stale.exists()  # a provably dead process's temporary file is swept


@pytest.mark.parametrize("sig,delay", [
    (signal.SIGKILL, 0.0), (signal.SIGKILL, 0.4), (signal.SIGTERM, 0.2),
    (signal.SIGHUP, 1.0), (signal.SIGKILL, "random")])
@pytest.mark.slow
def test_a_run_killed_at_any_moment_is_resumable(tmp_path, sig, delay):
    """From the moment the run folder exists: a checkpoint (episode 0 at least)."""
    if delay == "random":
        delay = float(np.random.default_rng().uniform(0, 2.0))
    proc = spawn("train", "recommended", "episodes.count=100000000", "--quiet",
                 "--checkpoint-seconds", "0", cwd=tmp_path)
    wait_for(lambda: list(tmp_path.glob("runs/*/[!.]*-s*")), proc)
    time.sleep(delay)
    proc.send_signal(sig)
    proc.communicate(timeout=60)
    if sig != signal.SIGKILL:  # as Ctrl-C: stopped after its chunk, checkpoint saved (a
        # signal before the handler is installed, while importing, kills it like SIGKILL)
        assert proc.returncode in (0, -sig), proc.stderr
    run = run_folder(tmp_path)
    before = count_episode_rows(run)
    res = cli("resume", run, "-n", "3", "--json", cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    done = json.loads(res.stdout)["episodes_done"]
    assert assert_consistent(run) == done and count_episode_rows(run) == done
    assert done >= 3 and before >= done - 3 - 0  # rows past the checkpoint were dropped
    info = json.loads((run / "run.json").read_text())
    assert info["status"] == "completed"
    traces = sorted(p.name for p in run.glob("train*.mcap"))
    lost = [t["file"] for t in info.get("lost_traces", [])]
    # every session's trace either survives or its loss is stated
    assert "train.mcap" in traces or "train.mcap" in lost or done == 3
    leftovers = [p.name for p in run.iterdir() if p.name.endswith(".tmp")]
    assert not leftovers


def _workers_of(proc, n, timeout=90.0):
    wait_for(lambda: len(alive_children(proc.pid)) >= n, proc, timeout)
    return alive_children(proc.pid)


def _gone(pids, timeout=30.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        live = [p for p in pids if _alive_not_zombie(p)]
        if not live:
            return []
        time.sleep(0.1)
    return live


def _alive_not_zombie(pid):
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat[stat.rindex(")") + 2] != "Z"


@pytest.mark.slow
def test_sigterm_stops_a_seed_group_and_evaluate_refuses_mixed_budgets(tmp_path):
    proc = spawn("train", "recommended", "episodes.count=100000000", "--seeds", "0-3",
                 "--no-trace", cwd=tmp_path)
    pids = _workers_of(proc, 2)
    wait_for(lambda: len(list(tmp_path.glob("runs/*/*/s*/run.json"))) >= 2, proc)
    time.sleep(1.0)
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=90)
    assert proc.returncode == 0, err
    assert "interrupted" in out
    assert not _gone(pids), "a worker survived its leader"
    group = next(tmp_path.glob("runs/recommended/*-seeds0-3"))
    manifest = json.loads((group / "group.json").read_text())
    assert manifest["status"] == "interrupted"
    for s in range(4):
        run = group / f"s{s}"
        info = json.loads((run / "run.json").read_text())
        assert info["status"] in ("interrupted", "created")
        assert manifest["episodes_done"][f"s{s}"] == info["episodes_done"]
        assert assert_consistent(run) == info["episodes_done"]  # resumable, rows agree
    assert any(manifest["episodes_done"][f"s{s}"] > 0 for s in range(4))
    refused = one_error_line(cli("evaluate", group, "--starts", "2", cwd=tmp_path))
    assert "different numbers of episodes" in refused and "--allow-mixed-budgets" in refused
    ok = cli("evaluate", group, "--starts", "2", "--allow-mixed-budgets", "--json",
             cwd=tmp_path)
    assert ok.returncode == 0, ok.stderr
    assert json.loads(ok.stdout)["mixed_budgets"] is True


@pytest.mark.slow
def test_sigkill_of_the_leader_leaves_no_worker_alive(tmp_path):
    proc = spawn("train", "recommended", "episodes.count=100000000", "--seeds", "0-1",
                 "--no-trace", cwd=tmp_path)
    pids = _workers_of(proc, 2)
    wait_for(lambda: len(list(tmp_path.glob("runs/*/*/s*/qtable.npz"))) >= 2, proc)
    time.sleep(0.5)
    proc.kill()
    proc.communicate(timeout=30)
    assert not _gone(pids), "a worker outlived a SIGKILLed leader"
    group = next(tmp_path.glob("runs/recommended/*-seeds0-1"))
    for s in (0, 1):  # the workers checkpointed as they went (SIGTERM from the kernel)
        assert_consistent(group / f"s{s}")
        res = cli("resume", group / f"s{s}", "-n", "2", "--no-trace", "--json", cwd=tmp_path)
        assert res.returncode == 0, res.stderr


@pytest.mark.slow
def test_sigterm_stops_a_study_with_real_budgets(tmp_path):
    proc = spawn("study", "recommended:episodes.count=100000000", "fast", "--seeds", "0-1",
                 "--starts", "2", cwd=tmp_path)
    pids = _workers_of(proc, 2)
    wait_for(lambda: len(list(tmp_path.glob("runs/*/*/s*/run.json"))) >= 2, proc)
    time.sleep(1.0)
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=90)
    assert proc.returncode == 0, err
    assert not _gone(pids), "a study worker survived"
    study = json.loads(next(tmp_path.glob("runs/studies/*/study.json")).read_text())
    assert study["status"] == "interrupted"
    row = study["rows"][0]
    assert row["status"] == "interrupted" and "success_mean" not in row
    for later in study["rows"][1:]:  # queued cells that never started report zero episodes
        assert later["status"] == "interrupted" and "success_mean" not in later
        assert later["episodes_done_per_seed"] == [0, 0]
    group = Path(row["group"]) if Path(row["group"]).is_absolute() else tmp_path / row["group"]
    real = [json.loads((group / f"s{s}" / "run.json").read_text())["episodes_done"]
            for s in (0, 1)]
    assert row["episodes_done_per_seed"] == real
    assert "interrupted" in out and f"{min(real):,}" in out
