"""A distributed study's cell folders: an interrupted cell is
continued from its checkpoint by the same command (no episode, evaluation or curve point
twice), and a cell folder that holds another run (a lost storage, another storage with the
same study name) is refused, never reused."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

ENV = dict(os.environ, RERUN="off", PYTHONPATH=str(Path(__file__).resolve().parents[1]))
RUN = Path("runs/studies/q/e0-thesis/s0")


def _study(tmp_path, episodes, db="cells.db", *extra, entry="thesis"):
    return [sys.executable, "-m", "forcerl_cli", "study", entry, "--seeds", "0",
            "--episodes", str(episodes), "--starts", "4", "--storage",
            f"sqlite:///{tmp_path / db}", "--study-name", "q", *extra]


def _episodes(run):
    lines = (run / "episodes.csv").read_text().splitlines()[1:]
    return [int(line.split(",")[0]) for line in lines]


@pytest.mark.slow
def test_an_interrupted_cell_continues_without_duplicates(tmp_path):
    episodes = 300_000  # more than the first chunk: the signal lands mid-cell
    proc = subprocess.Popen(_study(tmp_path, episodes), cwd=tmp_path, env=ENV,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    info = tmp_path / RUN / "run.json"  # written at episode 0; the rows only at the end
    deadline = time.monotonic() + 120
    while not info.exists():
        assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()
        time.sleep(0.02)
    time.sleep(3.0)  # well into the cell (it takes about a minute); the status tells below
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    info = json.loads((tmp_path / RUN / "run.json").read_text())
    assert info["status"] == "interrupted" and 0 < info["episodes_done"] < episodes, err
    again = subprocess.run(_study(tmp_path, episodes, "cells.db", "--json"), cwd=tmp_path,
                           env=ENV, capture_output=True, text=True, timeout=300)
    assert again.returncode == 0, again.stderr
    run = tmp_path / RUN
    assert _episodes(run) == list(range(1, episodes + 1))  # each episode once
    info = json.loads((run / "run.json").read_text())
    assert info["status"] == "completed" and info["episodes_done"] == episodes
    evals = [line.split(",")[0] for line in
             (run / "evaluations.csv").read_text().splitlines()[1:]]
    assert len(evals) == len(set(evals))
    curve = json.loads(again.stdout)["rows"][0]["curve"]["episode"]
    assert curve == sorted(set(curve)) and curve[-1] <= episodes


def test_a_cell_folder_holding_another_run_is_refused(tmp_path):
    first = subprocess.run(_study(tmp_path, 8), cwd=tmp_path, env=ENV, capture_output=True,
                           text=True, timeout=300)
    assert first.returncode == 0, first.stderr
    before = (tmp_path / RUN / "episodes.csv").read_bytes()
    # the storage is lost (or another storage has a study of the same name)
    res = subprocess.run(_study(tmp_path, 12, "other.db", entry="thesis:learning.terminal=absorb"),
                         cwd=tmp_path, env=ENV,
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 2 and "Traceback" not in res.stderr, res.stderr
    line = res.stderr.strip().splitlines()[-1]  # after the study's header line
    assert line.startswith("error: ") and str(RUN) in line and "holds another run" in line
    assert (tmp_path / RUN / "episodes.csv").read_bytes() == before
    assert json.loads((tmp_path / RUN / "run.json").read_text())["episodes_done"] == 8
