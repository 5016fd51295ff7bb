"""Resume (addrun): bit-for-bit continuation and refusals; ``forcerl report`` figures."""

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest
from clirun import invoke


@pytest.fixture
def exp(tmp_path):
    path = tmp_path / "exp.yaml"
    path.write_text("name: exp\nseed: 3\nepisodes:\n  count: 500\n  steps: 6\n"
                    "simulation:\n  step_duration: 0.5\n")
    return path


def train(exp, tmp_path, n):
    res = invoke("train", exp, "-n", n, "--json", "--runs-dir", tmp_path / "runs")
    assert res.exit_code == 0, res.output
    return Path(json.loads(res.stdout)["run_dir"])


def digest(run: Path) -> dict[str, str]:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(run.iterdir())
            if p.is_file()}


def test_resume_300_plus_200_equals_500(exp, tmp_path):
    full = train(exp, tmp_path, 500)
    part = train(exp, tmp_path, 300)
    res = invoke("addrun", part, "-n", 200, "--json")
    assert res.exit_code == 0, res.output
    with np.load(full / "qtable.npz") as a, np.load(part / "qtable.npz") as b:
        for key in ("Q", "visits", "guide", "episodes_done", "rng_state"):
            assert np.array_equal(a[key], b[key]), key
    assert (full / "episodes.csv").read_text() == (part / "episodes.csv").read_text()
    assert json.loads((part / "run.json").read_text())["episodes_done"] == 500


def test_refuses_a_folder_that_is_not_a_run(tmp_path):
    res = invoke("resume", tmp_path, "-n", 5)
    assert res.exit_code == 2 and "not a forcerl run folder" in res.output
    assert len(res.output.strip().splitlines()) == 1


@pytest.mark.parametrize("damage", ["truncate", "garbage", "fingerprint", "shape"])
def test_refusals_leave_the_run_unchanged(exp, tmp_path, damage):
    run = train(exp, tmp_path, 20)
    qt = run / "qtable.npz"
    if damage == "truncate":
        qt.write_bytes(qt.read_bytes()[: len(qt.read_bytes()) // 2])
        needle = "corrupt or truncated"
    elif damage == "garbage":
        qt.write_bytes(b"not a zip file at all")
        needle = "corrupt or truncated"
    elif damage == "fingerprint":
        cfg = (run / "config.yaml").read_text().replace("stiffness: 10000.0", "stiffness: 20000.0")
        (run / "config.yaml").write_text(cfg)
        needle = "fingerprint"
    else:
        cfg = (run / "config.yaml").read_text().replace("n_bins: 25", "n_bins: 20")
        (run / "config.yaml").write_text(cfg)
        needle = "(25, 25, 37)"
    before = digest(run)
    res = invoke("resume", run, "-n", 5)
    assert res.exit_code == 2, res.output
    assert needle in res.output and len(res.output.strip().splitlines()) == 1
    if damage == "fingerprint":
        with np.load(qt) as z:
            found = str(z["config_fingerprint"])
        assert found in res.output  # names both values
    if damage == "shape":
        assert "(20, 20, 37)" in res.output
    assert digest(run) == before


@pytest.mark.slow
def test_report_writes_the_figures(tmp_path):
    path = tmp_path / "r.yaml"
    path.write_text("name: r\nseed: 0\nepisodes:\n  count: 50\n  steps: 6\n"
                    "simulation:\n  step_duration: 0.5\n")
    run = train(path, tmp_path, 50)
    res = invoke("report", run, "--hold-force", 5)
    assert res.exit_code == 0, res.output
    names = {p.name for p in (run / "figures").glob("*.png")}
    assert {"guide_actions.png", "contact_force.png", "tool_xy_time.png", "tool_path.png",
            "learning_curve.png"} <= names
    assert all((run / "figures" / n).stat().st_size > 10_000 for n in names)


def train_group(tmp_path, *extra):
    res = invoke("train", "fast", "--seeds", "0-1", "-n", 40, *extra, "--json", "--runs-dir",
                 tmp_path / "runs")
    assert res.exit_code == 0, res.output
    return Path(json.loads(res.stdout)["group"])


@pytest.mark.slow
def test_report_draws_a_seed_group(tmp_path):
    """report GROUP: each seed's figures in its run folder, the seeds' curves together in
    GROUP/figures/."""
    group = train_group(tmp_path, "--eval-every", 10, "--eval-starts", 5)
    res = invoke("report", group)
    assert res.exit_code == 0, res.output
    for seed in ("s0", "s1"):
        assert f"{seed}: test from q = (1, 1): " in res.stdout
        names = {p.name for p in (group / seed / "figures").glob("*.png")}
        assert {"guide_actions.png", "learning_curve.png", "eval_curve.png"} <= names
    for name in ("learning_curves.png", "eval_curves.png"):
        png = group / "figures" / name
        assert png.stat().st_size > 10_000 and f"written: {png}" in res.stdout
    assert res.stderr == ""


@pytest.mark.slow
def test_report_of_a_group_says_what_it_leaves_out(tmp_path):
    """Without evaluations during training there is no greedy-success figure, and report
    says so for each seed."""
    group = train_group(tmp_path, "--eval-every", -1)
    res = invoke("report", group)
    assert res.exit_code == 0, res.output
    assert (group / "figures" / "learning_curves.png").exists()
    assert not (group / "figures" / "eval_curves.png").exists()
    assert res.stderr.splitlines() == [
        f"warning: s{i}: has no evaluations during training: left out of eval_curves.png"
        for i in range(2)]
