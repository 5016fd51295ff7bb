"""forcerl study over cells: the local pool and workers sharing a storage give one table."""

import json
import os
import subprocess
import sys
from pathlib import Path

import optuna
from clirun import all_succeed
from typer.testing import CliRunner

from forcerl_cli.cli.main import app
from forcerl_cli.runs.workers import alive_children

ARGS = ["study", "thesis", "thesis:learning.terminal=absorb", "--seeds", "0-2", "--episodes",
        "6", "--starts", "4", "--json"]


def _rows(out):
    return [(r["label"], r["success_per_seed"], r["episodes"], r["n_starts"]) for r in out["rows"]]


def test_workers_on_one_storage_match_the_local_study(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    before = set(alive_children())  # e.g. a database server other tests started
    local = CliRunner().invoke(app, ARGS)
    assert local.exit_code == 0, local.output
    local = json.loads(local.stdout)
    group = local["rows"][0]["group"]
    summary = json.loads((tmp_path / group / "eval" / "greedy" / "summary.json").read_text())
    assert summary["mean_success_rate"] == local["rows"][0]["success_mean"]
    # the curves, drawn by the figure process the pool leaves behind no trace of
    png = tmp_path / local["study"] / "success_curves.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert set(alive_children()) <= before

    env = dict(os.environ, RERUN="off", PYTHONPATH=str(Path(__file__).resolve().parents[1]))
    url = f"sqlite:///{tmp_path / 'cells.db'}"
    cmd = [sys.executable, "-m", "forcerl_cli", *ARGS, "--storage", url, "--study-name", "q"]
    workers = [subprocess.Popen(cmd + ["--runs-dir", f"w{i}"], cwd=tmp_path, env=env,
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
               for i in range(2)]
    outs = [json.loads(out) for out in all_succeed(workers)]
    # each worker prints the whole table, the same as the local study's, bit for bit
    assert _rows(outs[0]) == _rows(outs[1]) == _rows(local)
    trials = optuna.load_study(study_name="q", storage=url).get_trials()
    done = [t for t in trials if t.state == optuna.trial.TrialState.COMPLETE]
    assert sorted(t.params["cell"] for t in done) == list(range(6))  # each cell ran once
    assert all(t.user_attrs.get("surplus") for t in trials if t not in done)


def test_storage_needs_a_study_name_and_a_reachable_database(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    r = CliRunner().invoke(app, ARGS + ["--storage", "sqlite:///x.db"])
    assert r.exit_code == 2 and "--study-name" in r.stderr
    r = CliRunner().invoke(app, ARGS + ["--storage", "sqlite:///nodir/x.db", "--study-name", "q"])
    assert r.exit_code == 2 and r.stderr.strip() == \
        "error: --storage sqlite:///nodir/x.db: no such folder nodir"


def test_cells_are_taken_longest_first_and_each_once():
    from forcerl_cli.config import load_experiment
    from forcerl_cli.experiments.study_cells import cell_order

    short = load_experiment("fast", ["episodes.count=50"])
    long = load_experiment("fast", ["episodes.count=400"])
    sb3 = load_experiment("fast", ["learning.algorithm=dqn", "episodes.count=10"])
    # entries listed short, long, SB3 with 3 seeds each: SB3 first, then the long table, each
    # entry's seeds in their order
    assert cell_order([short, long, sb3], 3) == [6, 7, 8, 3, 4, 5, 0, 1, 2]
    assert cell_order([long, long], 2) == [0, 1, 2, 3]


def test_a_sweep_and_a_study_queue_are_not_mistaken_for_each_other(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    url = "sqlite:///m.db"
    cells = ["study", "thesis", "--seeds", "0", "--episodes", "2", "--starts", "2",
             "--storage", url, "--study-name", "cells", "--json"]
    r = CliRunner().invoke(app, cells)
    assert r.exit_code == 0, r.output
    (tmp_path / "space.yaml").write_text("learning.alpha: {low: 0.1, high: 0.5}\n")
    sweep = ["sweep", "thesis", "episodes.count=4", "evaluation.starts=2", "--space",
             "space.yaml", "--trials", "1", "--seeds", "0", "--storage", url, "-q"]
    not_a_sweep = ("error: study 'cells' in sqlite:///m.db was not made by forcerl sweep (it "
                   "holds the cells of a forcerl study)")
    for args, hint in ((["sweep", "show", "cells", "--storage", url], ""),
                       (["sweep", "best", "cells", "--storage", url, "--out", "b.yaml"], ""),
                       (sweep + ["--study-name", "cells"], "; pick another --study-name")):
        r = CliRunner().invoke(app, args)
        assert r.exit_code == 2 and r.stderr.strip() == not_a_sweep + hint, r.output
    assert not (tmp_path / "b.yaml").exists()
    r = CliRunner().invoke(app, sweep + ["--study-name", "sw"])
    assert r.exit_code == 0, r.output
    r = CliRunner().invoke(app, cells[:-2] + ["sw", "--json"])
    assert r.exit_code == 2 and r.stderr.strip() == (
        "error: study 'sw' in sqlite:///m.db is a forcerl sweep, not a study's cells; pick "
        "another --study-name")
