"""A spatial experiment through the command line: ``forcerl train panda`` trains the table
over 3-D tool bins into a run folder that records its engine and robot, ``forcerl resume``
continues it as one longer run, and what it cannot do is one line, exit 2."""

import hashlib
import json
from importlib import resources
from pathlib import Path

import numpy as np
import pytest
from clirun import invoke

pytest.importorskip("mujoco")

TINY = ("episodes.count=20", "episodes.steps=5", "evaluation.eval_starts=4",
        "evaluation.duration=0.25")
"""a spatial table run of a second: 20 episodes of 5 steps, 4 evaluation starts of 0.25 s"""


def one_error_line(res) -> str:
    """The one ``error: ...`` line of an ``invoke`` that exited 2 (asserted)."""
    lines = res.stderr.strip().splitlines()
    assert res.exit_code == 2, (res.exit_code, res.output)
    assert len(lines) == 1 and lines[0].startswith("error: "), res.stderr
    return lines[0]


def _train(runs: Path, *extra: str) -> Path:
    res = invoke("train", "panda", *TINY, *extra, "--runs-dir", runs, "--json", "-q")
    assert res.exit_code == 0, res.output
    return Path(json.loads(res.stdout)["run_dir"])


def _table(run: Path) -> dict[str, np.ndarray]:
    with np.load(run / "qtable.npz") as z:
        return {k: z[k] for k in z.files if k != "forcerl_version"}


def test_train_panda_writes_a_run_with_its_engine_and_robot(tmp_path):
    run = _train(tmp_path)
    info = json.loads((run / "run.json").read_text())
    assert info["status"] == "completed" and info["episodes_done"] == 20
    assert info["engine"].startswith("mujoco ")
    asset = Path(str(resources.files("forcerl_cli.sim") / "assets" / "panda.xml"))
    assert info["robot"] == {"model": "builtin:panda", "tool_site": "tool",
                             "sha256": hashlib.sha256(asset.read_bytes()).hexdigest()}
    rows = (run / "episodes.csv").read_text().splitlines()
    assert len(rows) == 21 and [int(r.split(",")[0]) for r in rows[1:]] == list(range(1, 21))
    assert (run / "evaluations.csv").exists()


def test_resume_is_one_longer_run_bit_for_bit(tmp_path):
    shifted = "perturbation.plate_shift_x=[-0.01, 0.01]"  # a plate pose drawn per episode
    whole = _train(tmp_path / "whole", "episodes.count=40", shifted)
    part = _train(tmp_path / "part", shifted)
    res = invoke("resume", part, "-n", 20, "--json", "-q")
    assert res.exit_code == 0, res.output
    a, b = _table(whole), _table(part)
    assert a.keys() == b.keys()
    for k in a:
        assert np.array_equal(a[k], b[k]), k
    assert int(b["counts"][0]) == 40 and np.abs(b["draws"][:, 1]).max() > 0
    assert (whole / "episodes.csv").read_text() == (part / "episodes.csv").read_text()


def test_a_corrupted_table_is_one_line_exit_2(tmp_path):
    run = _train(tmp_path)
    with np.load(run / "qtable.npz") as z:
        arrays = dict(z)
    arrays["Q"][0, 0, 0, 0, 0] = np.nan
    np.savez(run / "qtable.npz", **arrays)
    line = one_error_line(invoke("resume", run, "-n", 5))
    assert "qtable.npz" in line and "non-finite" in line
    (run / "qtable.npz").write_bytes(b"not a zip")
    assert "qtable.npz" in one_error_line(invoke("resume", run, "-n", 5))


def test_validate_names_the_robot_and_the_table_and_refuses_a_bad_model(tmp_path):
    res = invoke("validate", "panda")
    assert res.exit_code == 0, res.output
    assert "robot builtin:panda, 7 joints" in res.stdout and "Q-table " in res.stdout
    line = one_error_line(invoke("validate", "panda", f"scene.model={tmp_path / 'no.xml'}"))
    assert "scene.model" in line


def test_what_a_spatial_run_cannot_record_is_refused(tmp_path):
    line = one_error_line(invoke("train", "panda", *TINY, "--runs-dir", tmp_path,
                                 "--trace-episodes", "all"))
    assert "--trace-episodes" in line and "spatial" in line
    assert not (tmp_path / "panda").exists()


@pytest.mark.parametrize("args", [("train", "panda", "--seeds", "0-1"),
                                  ("study", "panda", "--seeds", "0"),
                                  ("sweep", "panda", "--space", "space.yaml")])
def test_groups_studies_and_sweeps_of_a_spatial_experiment_are_refused(args, tmp_path):
    line = one_error_line(invoke(*args, "--runs-dir", tmp_path))
    assert "spatial experiment (panda) is not supported yet" in line
    assert not any(tmp_path.iterdir())
