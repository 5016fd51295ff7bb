"""forcerl study: entries, ablation syntax, the comparison table."""

import json

import pytest
from typer.testing import CliRunner

from forcerl_cli.cli.main import app
from forcerl_cli.errors import ConfigError
from forcerl_cli.experiments.study import parse_entry


def test_entry_syntax_with_overrides_and_presets():
    e = parse_entry("thesis:learning.terminal=absorb,wall.side_walls=true")
    assert e.label == "thesis [learning.terminal=absorb, wall.side_walls=true]"
    cfg = e.config()
    assert cfg.learning.terminal == "absorb" and cfg.wall.side_walls
    with pytest.raises(ConfigError, match="no such experiment"):
        parse_entry("nothere.yaml")


@pytest.mark.slow
def test_study_trains_evaluates_and_tabulates(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    result = CliRunner().invoke(app, ["study", "thesis", "thesis:learning.terminal=absorb",
                                      "--seeds", "0-1", "--episodes", "5", "--starts", "4",
                                      "--json"])
    assert result.exit_code == 0, result.output
    out = json.loads(result.stdout)
    assert [r["label"] for r in out["rows"]] == ["thesis", "thesis [learning.terminal=absorb]"]
    for r in out["rows"]:
        assert r["episodes"] == 5 and r["n_starts"] == 4 and len(r["success_per_seed"]) == 2
        assert 0.0 <= r["success_ci95"][0] <= r["success_mean"] <= r["success_ci95"][1] <= 1.0
    saved = json.loads((tmp_path / out["study"] / "study.json").read_text())
    assert saved["rows"] == out["rows"]


def test_bad_entry_fails_before_training(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    result = CliRunner().invoke(app, ["study", "thesis", "thesis:learning.alpha=7"])
    assert result.exit_code == 2 and "learning.alpha = 7" in result.stderr
    assert not (tmp_path / "runs").exists()
