"""Ctrl-C and kill during training: a consistent checkpoint, never a corrupt Q-table."""

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from forcerl_cli.io.storage import read_episodes
from forcerl_cli.learners.qtable import load_run

pytestmark = pytest.mark.slow  # real processes, signals and kills

LONG = ["recommended", "episodes.count=100000000", "--quiet", "--no-trace"]


def start(tmp_path, extra=(), wait_for="run.json"):
    env = dict(os.environ, RERUN="off")
    proc = subprocess.Popen([sys.executable, "-m", "forcerl_cli", "train", *LONG, *extra],
                            cwd=tmp_path, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 60
    while not list(tmp_path.glob(f"runs/recommended/[!.]*/{wait_for}")):
        assert time.monotonic() < deadline and proc.poll() is None, proc.communicate()
        time.sleep(0.02)
    if wait_for == "run.json":
        time.sleep(1.5)  # compiled and training
    return proc, next(tmp_path.glob("runs/recommended/[!.]*"))


def test_ctrl_c_saves_a_checkpoint_that_resume_continues(tmp_path):
    proc, run = start(tmp_path)
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 0, err
    assert "interrupted" in out and "forcerl resume" in out
    info = json.loads((run / "run.json").read_text())
    assert info["status"] == "interrupted" and info["episodes_done"] > 0
    cfg, agent, _ = load_run(run)
    assert agent.episodes_done == info["episodes_done"]
    assert len(read_episodes(run)["episode"]) == agent.episodes_done
    done = agent.episodes_done
    resumed = subprocess.run([sys.executable, "-m", "forcerl_cli", "resume", str(run), "-n", "7",
                              "--json", "--no-trace"], cwd=tmp_path, capture_output=True,
                             text=True, env=dict(os.environ, RERUN="off"))
    assert resumed.returncode == 0, resumed.stderr
    assert json.loads(resumed.stdout)["episodes_done"] == done + 7
    assert len(read_episodes(run)["episode"]) == done + 7


def test_kill_never_leaves_a_corrupt_qtable(tmp_path):
    """Checkpoints after every chunk; SIGKILL at a few moments while they are written."""
    rng = np.random.default_rng(0)
    for i in range(3):
        folder = tmp_path / f"k{i}"
        folder.mkdir()
        proc, run = start(folder, ["--checkpoint-seconds", "0"], wait_for="qtable.npz")
        time.sleep(float(rng.uniform(0.0, 0.4)))
        proc.kill()
        proc.wait(timeout=30)
        cfg, agent, info = load_run(run)  # the last complete checkpoint loads
        assert np.isfinite(agent.Q).all()  # episode 0 at the earliest: always a checkpoint
        assert (agent.visits.sum() > 0) == (agent.episodes_done > 0)
        leftovers = [p for p in run.iterdir() if p.name.startswith(".") and p.name != ".lock"]
        assert all(p.suffix == ".tmp" for p in leftovers)  # temporaries, never a half file
        # resume accepts it and drops episode rows written after the checkpoint
        resumed = subprocess.run([sys.executable, "-m", "forcerl_cli", "resume", str(run), "-n",
                                  "3", "--json", "--no-trace"], cwd=folder, capture_output=True,
                                 text=True, env=dict(os.environ, RERUN="off"))
        assert resumed.returncode == 0, resumed.stderr
        assert len(read_episodes(run)["episode"]) == agent.episodes_done + 3
