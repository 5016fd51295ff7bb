"""The command line end to end, in a temporary folder, on tiny budgets."""

import json
import subprocess
import sys

import numpy as np
import pytest
from clirun import invoke


@pytest.fixture(autouse=True)
def in_tmp(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)



def train_json(*args):
    result = invoke("train", *args, "--json")
    assert result.exit_code == 0, result.output
    return json.loads(result.stdout)


def test_help_does_not_import_heavy_modules():
    code = ("import sys; from forcerl_cli.cli.main import app; import typer.main as m;"
            "m.get_command(app); import forcerl_cli;"
            "print([x for x in ('numba', 'mcap', 'rerun', 'matplotlib', 'numpy', 'gymnasium',"
            " 'torch', 'optuna') if x in sys.modules])")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"
    help_out = subprocess.run([sys.executable, "-m", "forcerl_cli", "train", "--help"],
                              capture_output=True, text=True)
    assert help_out.returncode == 0 and "override" in help_out.stdout


def test_train_writes_a_complete_run_folder(tiny):
    s = train_json(tiny)
    for key in ("run_dir", "episodes_done", "seed", "train_seconds", "substeps"):
        assert key in s
    assert s["episodes_done"] == 20 and s["seed"] == 1 and s["substeps"] > 0
    run = tmp_run = __import__("pathlib").Path(s["run_dir"])
    assert run.parent.name == "tiny" and run.name.endswith("-s1")
    names = {p.name for p in tmp_run.iterdir()}
    assert {"config.yaml", "command.txt", "run.json", "qtable.npz", "episodes.csv"} <= names
    info = json.loads((run / "run.json").read_text())
    assert info["status"] == "completed" and info["episodes_done"] == 20
    assert info["substeps"] == s["substeps"] and "forcerl_version" in info
    with np.load(run / "qtable.npz", allow_pickle=False) as z:
        assert z["Q"].shape == (25, 25, 37) and int(z["episodes_done"]) == 20
        assert set(z.files) >= {"visits", "guide", "rng_state", "format_version",
                                "config_fingerprint"}
    rows = (run / "episodes.csv").read_text().splitlines()
    assert rows[0].split(",")[:3] == ["episode", "mean_reward", "filtered"] and len(rows) == 21


def test_same_seed_gives_bit_identical_arrays(tiny):
    a = train_json(tiny)["run_dir"]
    b = train_json(tiny)["run_dir"]
    c = train_json(tiny, "seed=2")["run_dir"]
    with np.load(f"{a}/qtable.npz") as za, np.load(f"{b}/qtable.npz") as zb, \
            np.load(f"{c}/qtable.npz") as zc:
        for k in ("Q", "visits", "guide"):
            assert za[k].tobytes() == zb[k].tobytes()
        assert za["Q"].tobytes() != zc["Q"].tobytes()


def test_overrides_and_default_experiment():
    s = train_json("seed=4", "episodes.count=3", "episodes.steps=2")
    assert s["experiment"] == "recommended" and s["episodes_done"] == 3 and s["seed"] == 4


@pytest.mark.parametrize("args,needle", [
    (["learning.alpha=0"], "learning.alpha = 0: must be in (0, 1]"),
    (["learning.gamma=1"], "learning.gamma = 1: must be in [0, 1)"),
    (["learning.aplha=0.2"], "did you mean 'alpha'"),
    (["wall.stiffness=soft"], "wall.stiffness = 'soft': must be a number"),
    (["simulation.dt=0.003"], "must divide"),
    (["nosuchfile.yaml"], "no such experiment file"),
])
def test_bad_input_one_line_exit_2_nothing_written(tmp_path, args, needle):
    result = invoke("train", *args)
    assert result.exit_code == 2
    assert needle in result.stderr and "Traceback" not in result.output
    assert len(result.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "runs").exists()


def test_yaml_syntax_error(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("wall: {x1: 0.6\n")
    result = invoke("validate", bad)
    assert result.exit_code == 2 and "bad.yaml" in result.stderr and "line" in result.stderr


def test_validate_prints_resolved_config_or_every_error(tiny):
    ok = invoke("validate", tiny, "learning.alpha=0.3")
    assert ok.exit_code == 0 and "alpha: 0.3" in ok.stdout and "stiffness: 10000.0" in ok.stdout
    bad = invoke("validate", tiny, "learning.alpha=3", "learning.gamma=2")
    assert bad.exit_code == 2 and len(bad.stderr.strip().splitlines()) == 2
    assert "stiffness" in invoke("validate", "--explain").stdout


def test_blown_up_integrator_stops_with_advice(tiny):
    result = invoke("train", tiny, "wall.stiffness=1e9")
    assert result.exit_code == 2
    assert "wall.stiffness" in result.stderr and "simulation.dt" in result.stderr
    runs = list((__import__("pathlib").Path("runs") / "tiny").iterdir())
    info = json.loads((runs[0] / "run.json").read_text())
    assert info["status"] == "failed" and info["episodes_done"] == 0
    # only the episode-0 checkpoint written before training: nothing of the failed chunk
    with np.load(runs[0] / "qtable.npz") as z:
        assert int(z["episodes_done"]) == 0 and not z["visits"].any()


def test_resume_alias_continues(tiny):
    run = train_json(tiny)["run_dir"]
    out = invoke("addrun", run, "--episodes", "5", "--json")
    assert out.exit_code == 0, out.output
    assert json.loads(out.stdout)["episodes_done"] == 25


@pytest.mark.slow
def test_seed_group_runs_write_their_traces(tiny):
    from forcerl_cli.io.mcap_reader import read_trace
    from forcerl_cli.io.storage import read_episodes

    out = invoke("train", tiny, "--seeds", "0-1", "--json")
    assert out.exit_code == 0, out.output
    runs = [r["run_dir"] for r in json.loads(out.stdout)["runs"]]
    for run in runs:
        trace = read_trace(__import__("pathlib").Path(run) / "train.mcap")
        assert trace.count("/train/step") == read_episodes(run)["steps"].sum()
    refused = invoke("train", tiny, "--seeds", "0-1", "--rerun")
    assert refused.exit_code == 2 and "single run" in refused.stderr
