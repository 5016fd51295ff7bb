"""A sweep trial's run folders (issue 19, cases 5 and 7): a trial trains under the run
lock, so a concurrent ``resume`` of its run is refused with one line and loses nothing; and
a trial folder that holds an earlier run (the storage lost, or another storage with the
same study name) is never reused: the trial takes a fresh folder."""

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
from clirun import cli, one_error_line

from forcerl_cli.experiments.sweep import claim_folder

ENV = dict(os.environ, RERUN="off", PYTHONPATH=str(Path(__file__).resolve().parents[1]))
SPACE = "learning.success_bonus: {low: 1.0, high: 40.0}\n"


def _sweep(db, episodes, *extra):
    return ["sweep", "thesis", f"episodes.count={episodes}", "evaluation.starts=4",
            "--space", "space.yaml", "--trials", 1, "--seeds", 0, "--storage",
            f"sqlite:///{db}", "--study-name", "s", "--pruner", "none", *extra]


def test_a_running_trial_holds_its_runs_lock(tmp_path):
    (tmp_path / "space.yaml").write_text(SPACE)
    proc = subprocess.Popen([sys.executable, "-m", "forcerl_cli",
                             *map(str, _sweep(tmp_path / "a.db", 300_000))], cwd=tmp_path,
                            env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    run = tmp_path / "runs/sweeps/s/trials/0000/s0"
    try:
        deadline = time.monotonic() + 120
        while not (run / "run.json").exists():
            assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()
            time.sleep(0.02)
        res = cli("resume", run, "--episodes", 10, cwd=tmp_path)
        line = one_error_line(res)
        assert f"{run}: in use by process {proc.pid}" in line
        assert proc.poll() is None  # the trial trains on
    finally:
        proc.kill()
        proc.wait()


def test_claim_folder_never_hands_out_a_folder_twice(tmp_path):
    first = claim_folder(tmp_path / "trials" / "0000")
    (first / "run.json").write_text("{}")
    assert first.name == "0000"
    assert claim_folder(tmp_path / "trials" / "0000").name == "0000-2"
    assert claim_folder(tmp_path / "trials" / "0000").name == "0000-3"


@pytest.mark.slow
def test_a_lost_storage_does_not_reuse_a_trials_folder(tmp_path):
    (tmp_path / "space.yaml").write_text(SPACE)
    first = cli(*_sweep(tmp_path / "a.db", 8), cwd=tmp_path, timeout=300)
    assert first.returncode == 0, first.stderr
    old = tmp_path / "runs/sweeps/s/trials/0000"
    before = {p: p.read_bytes() for p in old.rglob("*") if p.is_file() and p.name != ".lock"}
    # the study's storage is lost: a new study of the same name numbers its trials from 0
    again = cli(*_sweep(tmp_path / "b.db", 12), cwd=tmp_path, timeout=300)
    assert again.returncode == 0, again.stderr
    assert "trials/0000 holds an earlier run" in again.stderr
    assert {p: p.read_bytes() for p in before} == before  # the old trial untouched
    new = tmp_path / "runs/sweeps/s/trials/0000-2"
    assert json.loads((new / "s0" / "run.json").read_text())["episodes_done"] == 12
    assert len((new / "s0" / "episodes.csv").read_text().splitlines()) == 13
