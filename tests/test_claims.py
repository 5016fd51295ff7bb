"""The README's result table has one command: ``benchmarks/claims.py`` measures every row on
training seeds disjoint from those its settings were chosen on, and on held-out evaluation
starts; ``--quick`` runs the same commands on tiny budgets.  The 300-episode preset loads."""

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import pytest

from forcerl_cli.config import load_experiment
from forcerl_cli.runs.groups import parse_seeds

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "benchmarks" / "claims.py"


def _claims_module():
    spec = importlib.util.spec_from_file_location("claims", SCRIPT)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules["claims"] = mod  # its dataclasses look their module up
    spec.loader.exec_module(mod)
    return mod


def test_fast_300_loads_with_its_300_episodes():
    cfg = load_experiment(ROOT / "experiments" / "fast-300.yaml")
    assert cfg.name == "fast-300" and cfg.episodes.count == 300
    assert cfg.learning.state == "tool_position"


def test_every_claim_is_measured_on_seeds_its_settings_were_not_chosen_on():
    claims = _claims_module()
    keys = {c.key for c in claims.CLAIMS}
    assert {"thesis", "recommended", "fast", "fast-300"} <= keys
    for c in claims.CLAIMS:
        load_experiment(ROOT / c.experiment if c.experiment.endswith(".yaml") else c.experiment)
        chosen = set() if c.chosen_on.startswith("none") else set(parse_seeds(c.chosen_on))
        assert len(parse_seeds(c.seeds)) >= 10, c.key
        assert not chosen & set(parse_seeds(c.seeds)), c.key
    assert claims.HELD_OUT_EVAL_SEED not in (20250401, 777)  # the starts settings were chosen on
    # fast-300 was chosen on the shared held-out starts too: its claim has starts of its own
    (fast_300,) = (c for c in claims.CLAIMS if c.key == "fast-300")
    assert fast_300.starts_seed(None) not in (20250401, 777, claims.HELD_OUT_EVAL_SEED)


@pytest.mark.slow
def test_claims_quick_runs_the_commands_and_reports_the_worst_seed(tmp_path):
    res = subprocess.run([sys.executable, str(SCRIPT), "--quick", "--only", "fast-300",
                          "--json", "--runs-dir", str(tmp_path)],
                         capture_output=True, text=True, cwd=tmp_path, check=False)
    assert res.returncode == 0, res.stderr
    out = json.loads(res.stdout)
    assert out["quick"] is True
    (row,) = out["rows"]
    assert row["key"] == "fast-300" and row["episodes"] == 20 and row["n_starts"] == 10
    assert row["seeds"] == "500-501" and len(row["success_per_seed"]) == 2
    assert row["worst_seed"] == min(row["success_per_seed"]) <= row["success_mean"]
    assert 0.0 <= row["plus_x"] <= 1.0
    study, evaluate = out["commands"]
    assert study.startswith("forcerl study experiments/fast-300.yaml:evaluation.seed=")
    assert evaluate.startswith("forcerl evaluate ") and "--baselines" in evaluate
    # the runs were trained on the held-out evaluation starts, as the table says
    (group,) = (tmp_path / "fast-300").iterdir()
    for seed in (500, 501):
        cfg = load_experiment(group / f"s{seed}" / "config.yaml")
        assert cfg.seed == seed and cfg.evaluation.seed == row["eval_seed"]
