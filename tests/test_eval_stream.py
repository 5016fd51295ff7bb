"""``evaluate --trace all`` streams each start's 1 ms samples to ``eval.mcap``: memory stays
bounded however many starts are traced, and the file and results equal the in-memory path."""

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from forcerl_cli import load_experiment
from forcerl_cli.cli.main import app
from forcerl_cli.evaluation.protocol import evaluate, parse_policy
from forcerl_cli.io import mcap_reader, resources, trace_sinks
from forcerl_cli.learners import qtable

runner = CliRunner()


@pytest.fixture
def run_dir(tiny, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    out = runner.invoke(app, ["train", str(tiny), "--json", "--no-trace"])
    assert out.exit_code == 0, out.output
    return tmp_path / json.loads(out.stdout)["run_dir"]


def test_streamed_estimate_of_trace_all_does_not_grow_with_the_starts(tiny):
    cfg = load_experiment(tiny)
    rec = {n: resources.evaluation_estimate(cfg, n, 6.0, n, streamed=True).parts["1 ms records"]
           for n in (1, 200, 100_000)}
    assert rec[1] == rec[200] == rec[100_000]
    held = resources.evaluation_estimate(cfg, 200, 6.0, 200).parts["1 ms records"]
    assert held[0] > 50 * rec[200][0]  # the in-memory path grows with the traced starts


def test_trace_all_on_many_starts_passes_a_limit_the_held_traces_would_break(
        run_dir, monkeypatch):
    cfg = load_experiment(run_dir / "config.yaml")
    n, duration = 60, 0.5
    streamed = resources.evaluation_estimate(cfg, n, duration, n, streamed=True).total
    held = resources.evaluation_estimate(cfg, n, duration, n).total
    limit = held // 2  # above the streamed estimate and the Q-table, below the held traces
    assert held > limit > 2 * streamed
    monkeypatch.setenv(resources.ENV, str(limit))
    out = runner.invoke(app, ["evaluate", str(run_dir), "--starts", str(n), "--duration",
                              str(duration), "--trace", "all", "--json"])
    assert out.exit_code == 0, out.output
    folder = run_dir / "eval" / f"greedy-starts{n}-{duration:g}s"  # named apart
    monkeypatch.delenv(resources.ENV)  # the limit was the evaluation's, not this check's
    ev = mcap_reader.read_trace(folder / "eval.mcap")  # every chunk CRC checked
    assert ev.count("/eval/run") == n and all(ev.topics["/eval/run"]["traced"])
    rows = np.bincount(ev.topics["/eval/sim"]["run"], minlength=n)
    ref = evaluate(cfg, parse_policy("greedy", cfg.control.n_actions),
                   guide=qtable.load_run(run_dir)[1].guide, n_starts=n,
                   duration=duration, trace="all")
    assert rows.tolist() == [len(ref.traces[i].record) for i in range(n)]
    assert rows.tolist() == [round(duration / cfg.simulation.dt)] * n  # substeps simulated
    summary = json.loads((folder / "summary.json").read_text())
    assert summary["successes"] == ref.successes and summary["n_starts"] == n
    assert not list(folder.glob(".*tmp"))


@pytest.mark.parametrize("trace", [(0, 3), "all"])
def test_streamed_starts_and_file_equal_the_in_memory_path(run_dir, tmp_path, trace):
    cfg = load_experiment(run_dir / "config.yaml")
    policy = parse_policy("greedy", cfg.control.n_actions)
    guide = qtable.load_run(run_dir)[1].guide
    kw = dict(guide=guide, n_starts=5, duration=0.3, hold_force=5.0, trace=trace)
    held = evaluate(cfg, policy, **kw)
    w = trace_sinks.EvalTraceWriter(tmp_path / "streamed.mcap", cfg)
    got = []

    def on_start(sr, tr):
        got.append((sr, tr))
        w.add(policy.name, sr, tr)

    streamed = evaluate(cfg, policy, on_start=on_start, **kw)
    w.close()
    assert streamed.starts == held.starts and streamed.traces == {}
    assert [sr for sr, _ in got] == list(held.starts)
    assert {sr.index for sr, tr in got if tr is not None} == set(held.traces)
    for sr, tr in got:
        if tr is not None:
            assert np.array_equal(tr.record, held.traces[sr.index].record)
            assert tr.events == held.traces[sr.index].events
    bulk = trace_sinks.write_eval_trace(tmp_path / "bulk.mcap", cfg, [held])
    a, b = (mcap_reader.read_trace(p) for p in (bulk, tmp_path / "streamed.mcap"))
    assert a.topics.keys() == b.topics.keys()
    for topic, cols in a.topics.items():
        for key, col in cols.items():
            assert np.array_equal(np.asarray(col), np.asarray(b.topics[topic][key])), (topic, key)


def test_a_streamed_trace_too_big_for_the_disk_is_refused_before_it_is_written(tmp_path):
    resources.check_trace_disk(tmp_path / "eval" / "x", 1000)  # a small one fits
    with pytest.raises(resources.ResourceError, match="of disk.*lower --starts"):
        resources.check_trace_disk(tmp_path / "eval" / "x", 10**18)
    assert not (tmp_path / "eval").exists()
