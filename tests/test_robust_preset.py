"""The robust preset: it loads, equals its package copy, trains every factor of the default
robustness suite over a range that holds all the suite's levels and combinations, and trains
and evaluates under the suite on a tiny budget."""

import filecmp
import json
from pathlib import Path

from clirun import invoke

from forcerl_cli.config import load_experiment, preset_path
from forcerl_cli.evaluation.robustness import load_suite

ROOT = Path(__file__).resolve().parents[1]


def test_robust_loads_and_matches_its_package_copy():
    path = ROOT / "experiments" / "robust.yaml"
    cfg = load_experiment(path)
    assert cfg.name == "robust" and cfg.perturbation.randomised
    assert filecmp.cmp(path, preset_path("robust"), shallow=False)


def test_robust_trains_through_every_level_of_the_default_suite():
    """Each level a suite evaluates, alone or in a combination, lies in the training range."""
    cfg, suite = load_experiment("robust"), load_suite(None)
    levels = {k: set(v) for k, v in suite.factors.items()}
    for combo in suite.combinations.values():
        for k, v in combo.items():
            levels.setdefault(k, set()).add(v)
    for name, values in levels.items():
        factor = getattr(cfg.perturbation, name)
        assert factor.ranged, name
        assert factor.lo <= min(values) and max(values) <= factor.hi, (name, factor, values)


def test_robust_trains_and_runs_the_suite_on_a_tiny_budget(tmp_path):
    res = invoke("train", "robust", "-n", "30", "--runs-dir", tmp_path, "-q", "--no-trace",
                 "--json", "evaluation.eval_every=-1")
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout)
    assert out["status"] == "completed" and out["episodes_done"] == 30
    run = Path(out["run_dir"])
    res = invoke("robustness", run, "--json", "--starts", "3", "--duration", "1")
    assert res.exit_code == 0, res.output
    (col,) = json.loads(res.stdout)["columns"]
    kinds = {c["kind"] for c in col["conditions"]}
    assert {"nominal", "factor", "combination", "all"} <= kinds
    assert all(c["starts"] == 3 and 0.0 <= c["success_rate"] <= 1.0
               for c in col["conditions"])



def test_robust_claim_refuses_a_bad_suite_file_in_one_line_before_training(tmp_path):
    import subprocess
    import sys

    suite = tmp_path / "nosuch.yaml"
    res = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "robust_claim.py"),
                          "--seeds", "0", "--suite", str(suite), "--runs-dir",
                          str(tmp_path / "runs")], capture_output=True, text=True)
    assert res.returncode == 2, res.stderr
    assert res.stderr.strip().splitlines() == [f"robust_claim: {suite}: no such suite file"]
    assert not (tmp_path / "runs").exists()  # nothing was trained
