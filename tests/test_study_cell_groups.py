"""A distributed study's entry groups are seed groups: each has a ``group.json`` with every
seed's status and episodes, so ``forcerl evaluate GROUP`` works after the study is stopped
by Ctrl-C (naming the seeds without training) and after it finishes.

Every command runs as a real ``python -m forcerl_cli`` process on a SQLite storage; the
signal is the operating system's.
"""

import json
import signal

import pytest
from clirun import cli, one_error_line, spawn, wait_for

from forcerl_cli.io.storage import read_episodes

pytestmark = pytest.mark.slow  # real processes and signals

N = 4000
GROUP = "runs/studies/g/e0-fast"


def _command(tmp_path):
    return ["study", "fast", "--seeds", "0-2", "--episodes", N, "--starts", "2",
            "--storage", f"sqlite:///{tmp_path / 'cells.db'}", "--study-name", "g"]


def _status(run):
    try:
        return json.loads((run / "run.json").read_text())["status"]
    except (OSError, ValueError, KeyError):
        return None


def test_ctrl_c_of_a_distributed_study_leaves_a_group_that_evaluates(tmp_path):
    group = tmp_path / GROUP
    proc = spawn(*_command(tmp_path), cwd=tmp_path)
    wait_for(lambda: any(_status(group / f"s{s}") == "running" for s in range(3)), proc,
             timeout=180)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=180)
    manifest = json.loads((group / "group.json").read_text())
    assert manifest["status"] == "interrupted", err
    assert manifest["seeds"] == [0, 1, 2] and manifest["runs"] == ["s0", "s1", "s2"]
    done = {}
    for s in range(3):  # every seed has a folder, a status and its real episodes
        info = json.loads((group / f"s{s}" / "run.json").read_text())
        assert manifest["run_status"][f"s{s}"] == info["status"]
        assert manifest["episodes_done"][f"s{s}"] == info["episodes_done"]
        done[s] = info["episodes_done"]
    untrained = [s for s, d in done.items() if d == 0]
    assert untrained, "the signal came after every seed had begun: no seed to check"
    assert all(manifest["run_status"][f"s{s}"] == "created" for s in untrained)
    if len(set(done.values())) > 1:  # refused for the mixed budgets, naming the seeds
        line = one_error_line(cli("evaluate", group, "--starts", "2", cwd=tmp_path))
        assert all(f"seed {s}: 0" in line for s in untrained)
        assert "--allow-mixed-budgets" in line
    ev = cli("evaluate", group, "--starts", "2", "--allow-mixed-budgets", "--json",
             cwd=tmp_path)
    assert ev.returncode == 0, ev.stderr
    assert {r["seed"]: r["episodes_done"] for r in json.loads(ev.stdout)["seeds"]} == done
    # the same command finishes the study; the group then evaluates with no flag
    again = cli(*_command(tmp_path), "--json", cwd=tmp_path, timeout=600)
    assert again.returncode == 0, again.stderr
    manifest = json.loads((group / "group.json").read_text())
    assert manifest["status"] == "completed"
    assert manifest["episodes_done"] == {f"s{s}": N for s in range(3)}
    assert manifest["run_status"] == {f"s{s}": "completed" for s in range(3)}
    for s in range(3):
        assert list(read_episodes(group / f"s{s}")["episode"]) == list(range(1, N + 1))
    ev = cli("evaluate", group, "--starts", "2", "--json", cwd=tmp_path)
    assert ev.returncode == 0, ev.stderr
    assert {r["seed"]: r["episodes_done"] for r in json.loads(ev.stdout)["seeds"]} == \
        {s: N for s in range(3)}


def test_a_finished_distributed_study_with_two_workers_leaves_a_group_that_evaluates(
        tmp_path):
    res = cli(*_command(tmp_path), "--jobs", "2", "--json", cwd=tmp_path, timeout=600)
    assert res.returncode == 0, res.stderr
    group = tmp_path / GROUP
    manifest = json.loads((group / "group.json").read_text())
    assert manifest["status"] == "completed" and manifest["experiment"] == "fast"
    assert manifest["run_status"] == {f"s{s}": "completed" for s in range(3)}
    ev = cli("evaluate", group, "--starts", "2", "--json", cwd=tmp_path)
    assert ev.returncode == 0, ev.stderr
    assert sorted(r["seed"] for r in json.loads(ev.stdout)["seeds"]) == [0, 1, 2]
