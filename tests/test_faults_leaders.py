"""Leaders and their workers: a seed group's leader killed outright, a study stopped by
Ctrl-C and continued by the same command.

Every command runs as a real ``python -m forcerl_cli`` process; signals, kills and exit
statuses are the operating system's.
"""

import json
import os
import signal
import time
from pathlib import Path

import pytest
from clirun import cli, one_error_line, spawn, wait_for

from forcerl_cli.io.storage import read_episodes
from forcerl_cli.learners.qtable import load_run
from forcerl_cli.runs.workers import alive_children

pytestmark = pytest.mark.slow  # real processes, signals and kills


def _alive(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat[stat.rindex(")") + 2] != "Z"


def _survivors(pids, timeout=60.0):
    """The processes of ``pids`` still alive after waiting up to ``timeout`` s for all."""
    deadline = time.monotonic() + timeout
    while (live := [p for p in pids if _alive(p)]) and time.monotonic() < deadline:
        time.sleep(0.1)
    return live


def _seed_folders(group: Path) -> list[Path]:
    return sorted(p for p in group.iterdir() if p.is_dir() and not p.name.startswith("."))


def test_a_killed_group_leader_stops_its_workers_and_leaves_only_resumable_seeds(tmp_path):
    proc = spawn("train", "fast", "episodes.count=100000000", "--seeds", "0-5", "--no-trace",
                 cwd=tmp_path)
    wait_for(lambda: list(tmp_path.glob("runs/fast/*/s*/run.json")), proc)
    workers = alive_children(proc.pid)
    proc.kill()
    proc.wait(timeout=30)  # (its pipes stay open while a worker saves its run)
    # a worker still loading or compiling the kernels stops after its first chunk
    assert not _survivors(workers, timeout=300), "a worker outlived its SIGKILLed leader"
    proc.communicate(timeout=30)
    group = next(tmp_path.glob("runs/fast/*-seeds0-5"))
    seeds = _seed_folders(group)
    assert [p.name for p in group.iterdir() if p.is_file()] == ["group.json"]
    # a worker begins no seed once its leader is gone: at most one seed per worker exists
    assert 1 <= len(seeds) <= min(6, os.cpu_count() or 1)
    hidden = [p.name for p in group.iterdir() if p.name.startswith(".")]
    assert all(n.startswith(".new.pid") and n.endswith(".tmp") for n in hidden), hidden
    for run in seeds:  # never an empty folder: each holds a checkpoint and a status
        info = json.loads((run / "run.json").read_text())
        assert info["status"] in ("created", "running", "interrupted"), info["status"]
        _, agent, _ = load_run(run)
        assert agent.episodes_done == info["episodes_done"]
        res = cli("resume", run, "-n", "2", "--no-trace", "--json", cwd=tmp_path)
        assert res.returncode == 0, res.stderr
        assert json.loads(res.stdout)["episodes_done"] == info["episodes_done"] + 2


def test_ctrl_c_of_a_study_leaves_every_seed_resumable_and_the_same_command_continues(
        tmp_path):
    n = 4000
    command = ["study", "fast", "--seeds", "0-3", "--episodes", n, "--starts", "2",
               "--jobs", "2"]
    proc = spawn(*command, cwd=tmp_path)
    wait_for(lambda: list(tmp_path.glob("runs/fast/*/s*/run.json")), proc, timeout=180)
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=180)
    assert proc.returncode == 0, err
    assert "the same command continues" in out
    (group,) = tmp_path.glob("runs/fast/*-seeds0-3")
    manifest = json.loads((group / "group.json").read_text())
    assert manifest["status"] == "interrupted"
    done = {}
    for s in range(4):  # every seed has a folder, a checkpoint and a status
        run = group / f"s{s}"
        info = json.loads((run / "run.json").read_text())
        assert manifest["run_status"][f"s{s}"] == info["status"]
        assert manifest["episodes_done"][f"s{s}"] == info["episodes_done"]
        assert load_run(run)[1].episodes_done == info["episodes_done"]
        done[s] = info["episodes_done"]
    untrained = [s for s, d in done.items() if d == 0]
    assert untrained, "the signal came after every seed had begun: no seed to check"
    # evaluate GROUP: refused for the mixed budgets, naming the seeds without training...
    line = one_error_line(cli("evaluate", group, "--starts", "2", cwd=tmp_path))
    assert all(f"seed {s}: 0" in line for s in untrained) and "--allow-mixed-budgets" in line
    # ...and with the flag it reports what each seed trained
    ev = cli("evaluate", group, "--starts", "2", "--allow-mixed-budgets", "--json",
             cwd=tmp_path)
    assert ev.returncode == 0, ev.stderr
    per_seed = {r["seed"]: r["episodes_done"] for r in json.loads(ev.stdout)["seeds"]}
    assert per_seed == done
    # the same command continues the study in its folders: no seed trained twice
    again = cli(*command, "--json", cwd=tmp_path, timeout=600)
    assert again.returncode == 0, again.stderr
    result = json.loads(again.stdout)
    assert result["status"] == "completed"
    assert [p.name for p in tmp_path.glob("runs/studies/*")] == [Path(result["study"]).name]
    assert list(tmp_path.glob("runs/fast/*-seeds0-3")) == [group]
    for s in range(4):
        rows = read_episodes(group / f"s{s}")["episode"]
        assert list(rows) == list(range(1, n + 1))  # each episode once
    assert json.loads((group / "group.json").read_text())["status"] == "completed"


def test_a_killed_study_is_continued_by_the_same_command(tmp_path):
    n = 3000
    command = ["study", "fast", "--seeds", "0-2", "--episodes", n, "--starts", "2",
               "--jobs", "2"]
    proc = spawn(*command, cwd=tmp_path)
    wait_for(lambda: list(tmp_path.glob("runs/fast/*/s*/run.json")), proc, timeout=180)
    workers = alive_children(proc.pid)
    proc.kill()
    proc.wait(timeout=30)
    assert not _survivors(workers, timeout=300), "a study worker outlived its leader"
    proc.communicate(timeout=30)
    (study,) = tmp_path.glob("runs/studies/*")
    assert json.loads((study / "study.json").read_text())["status"] == "running"
    again = cli(*command, cwd=tmp_path, timeout=600)
    assert again.returncode == 0, again.stderr
    assert f"continuing the interrupted study {study.relative_to(tmp_path)}" in again.stderr
    assert list(tmp_path.glob("runs/studies/*")) == [study]
    assert json.loads((study / "study.json").read_text())["status"] == "completed"
    (group,) = tmp_path.glob("runs/fast/*-seeds0-2")
    for s in range(3):  # each episode once, whichever session trained it
        assert list(read_episodes(group / f"s{s}")["episode"]) == list(range(1, n + 1))
