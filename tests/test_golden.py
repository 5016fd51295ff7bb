"""Golden Q-tables: the same preset, seed and episodes give these bytes, bit for bit.

The digests were taken before the training run got its one owner (``docs/architecture.md``);
a refactor of the run, the learners or the kernels must keep them.  A deliberate change of
the physics or the learning rule changes them: re-take them with this file's ``digest`` and
say why in the commit.  Evaluation during training and a resume must not move them either.
"""

import hashlib
import json

import numpy as np
import pytest
from clirun import invoke

GOLDEN = [  # preset, episodes, SHA-256 of Q, visits and guide (seed 0, the presets' own)
    ("fast", 300, "917a4f48e767e357c528201d76594262ded8ed72bce4c6b95ac312abd025f02b"),
    ("thesis", 100, "d9bb99d61f49489035666830073c1c1f13474cd7168e5b9519ba5b9477c383b3"),
    ("recommended", 60, "6d9a73c05b5c497e0101da2d9bc1969e3a334a58e44227244ac1b664de83c388"),
    ("robust", 100, "7b3f4580570a8f3bff75a504180dd578985c2a1f539f6efc4a7edf32e21b5ab3"),
]


def digest(run_dir) -> str:
    z = np.load(f"{run_dir}/qtable.npz", allow_pickle=False)
    h = hashlib.sha256()
    for key in ("Q", "visits", "guide"):
        h.update(np.ascontiguousarray(z[key]).tobytes())
    return h.hexdigest()


def _train(tmp_path, *args):
    res = invoke("train", *args, "--runs-dir", tmp_path / "runs", "--no-trace", "-q", "--json")
    assert res.exit_code == 0, res.output
    return json.loads(res.stdout)["run_dir"]


@pytest.mark.parametrize(("preset", "episodes", "want"), GOLDEN, ids=[g[0] for g in GOLDEN])
def test_a_preset_trains_the_golden_table(tmp_path, preset, episodes, want):
    assert digest(_train(tmp_path, preset, "-n", episodes)) == want


def test_resuming_gives_the_golden_table_too(tmp_path):
    run = _train(tmp_path, "fast", "-n", 120, "--eval-every", "-1")
    res = invoke("resume", run, "-n", 180, "-q", "--json")
    assert res.exit_code == 0, res.output
    assert digest(run) == GOLDEN[0][2]
