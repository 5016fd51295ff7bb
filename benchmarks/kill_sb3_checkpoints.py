"""``kill -9`` of an SB3 resume at random moments of its checkpoints, again and again.

    PYTHONPATH=$PWD python benchmarks/kill_sb3_checkpoints.py [--kills 12] [--seed 7]

Trains a tiny DQN run (10 episodes), then repeats: start ``forcerl resume RUN -n 100000
--checkpoint-seconds 0`` (a checkpoint after every env step), wait for its first new
checkpoint, sleep a delay drawn from ``U(0, 0.6)`` s (a seeded generator), SIGKILL it, and
try ``forcerl resume RUN -n 1``.  Prints how many of those resumes succeeded, and where the
kills landed: how often run.json was left one checkpoint behind ``sb3_checkpoint.npz`` (the
window in which older forcerl refused the run as tampered) and how often a torn temporary
file was left (killed while writing the checkpoint).  ``tests/test_sb3_files.py`` runs a
shorter loop of the same kind.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ENV = dict(os.environ, RERUN="off")
TINY = ["learning.algorithm=dqn", "sb3.learning_starts=20", "sb3.buffer_size=2000"]


def forcerl(*args: object, cwd: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "forcerl_cli", *map(str, args)], cwd=cwd,
                          env=ENV, capture_output=True, text=True, timeout=600)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--kills", type=int, default=12)
    ap.add_argument("--seed", type=int, default=7)
    args = ap.parse_args()
    rng = np.random.default_rng(args.seed)
    with tempfile.TemporaryDirectory() as tmp:
        cwd = Path(tmp)
        res = forcerl("train", "fast", *TINY, "-n", 10, "--json", cwd=cwd)
        run = Path(json.loads(res.stdout)["run_dir"])
        run = run if run.is_absolute() else cwd / run
        ckpt = run / "sb3_checkpoint.npz"
        resumed = behind = torn = 0
        for _ in range(args.kills):
            seen = ckpt.stat().st_mtime_ns
            proc = subprocess.Popen([sys.executable, "-m", "forcerl_cli", "resume", str(run),
                                     "-n", "100000", "--checkpoint-seconds", "0", "-q"],
                                    cwd=cwd, env=ENV, stdout=subprocess.DEVNULL,
                                    stderr=subprocess.DEVNULL)
            while ckpt.stat().st_mtime_ns == seen and proc.poll() is None:
                time.sleep(0.01)
            time.sleep(float(rng.uniform(0.0, 0.6)))
            os.kill(proc.pid, signal.SIGKILL)
            proc.wait()
            with np.load(ckpt, allow_pickle=False) as npz:
                meta = json.loads(str(npz["meta"]))
            info = json.loads((run / "run.json").read_text())
            behind += meta["episodes_done"] != info["episodes_done"]
            torn += bool(list(run.glob(".sb3_checkpoint.npz.pid*.tmp")))
            res = forcerl("resume", run, "-n", 1, "-q", cwd=cwd)
            resumed += res.returncode == 0
            if res.returncode:
                print(res.stderr.strip())
    print(f"kills {args.kills}: resumed {resumed}, run.json left behind the checkpoint "
          f"{behind}, torn temporary left {torn}")


if __name__ == "__main__":
    main()
