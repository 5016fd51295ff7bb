"""What every command's help and the bare ``forcerl`` show a user; one-line usage errors."""

import re
from pathlib import Path

import pytest
import typer.main
from clirun import invoke

from forcerl_cli.cli.examples import EXAMPLES
from forcerl_cli.cli.main import app
from forcerl_cli.config import preset_names

ROOT = typer.main.get_command(app)
COMMANDS = sorted(ROOT.commands)


def squeezed(text):
    """``text`` without any whitespace: a help text's words survive wrapping at any width."""
    return "".join(text.split())


@pytest.mark.parametrize("name", COMMANDS)
def test_help_shows_every_help_text_as_written(name):
    result = invoke(name, "--help")
    assert result.exit_code == 0, result.output
    shown = squeezed(result.stdout)
    cmd = ROOT.commands[name]
    texts = [cmd.help or ""] + [p.help for p in cmd.params if getattr(p, "help", None)]
    assert len(texts) > 1
    for text in texts:  # brackets ([default: ...], [key=value ...], [s]) included
        assert squeezed(text) in shown, text
    assert shown.count("[") >= sum(t.count("[") for t in texts)


def test_sweep_help_keeps_the_experiment_and_its_overrides():
    assert "EXPERIMENT [key=value ...] to sweep" in " ".join(invoke("sweep", "--help")
                                                           .stdout.split())


@pytest.mark.parametrize("name", COMMANDS)
def test_help_ends_with_examples_of_the_command(name):
    out = invoke(name, "--help").stdout
    examples = out[out.index("Examples:"):]
    assert len(EXAMPLES[name]) >= 1
    for cmd, what in EXAMPLES[name]:
        assert cmd in examples and what in examples  # one line each, not rewrapped
        assert cmd.split()[:2] == ["forcerl", name]


def test_every_command_has_examples_and_they_parse(tmp_path, monkeypatch):
    """Each example's options and arguments are the command's own (placeholders for the run
    folders; click parses, the command is not run)."""
    import shlex

    assert set(EXAMPLES) == set(COMMANDS)
    monkeypatch.chdir(tmp_path)
    for name in COMMANDS:
        for line, _ in EXAMPLES[name]:
            words = shlex.split(line)[1:]
            ctx = ROOT.make_context("forcerl", list(words), resilient_parsing=False)
            with ctx:
                sub = ROOT.commands[words[0]]
                sub.make_context(words[0], words[1:], parent=ctx)


def test_version_without_heavy_imports():
    import subprocess
    import sys

    code = ("import sys; from forcerl_cli.cli.main import main; sys.argv = ['forcerl', "
            "'--version']\ntry:\n    main()\nexcept SystemExit as e:\n    assert not e.code\n"
            "print([x for x in ('numba', 'mcap', 'rerun', 'numpy', 'gymnasium', 'torch',"
            " 'optuna') if x in sys.modules])")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    first, imported = out.stdout.strip().splitlines()
    assert re.fullmatch(r"forcerl \d+\.\d+\.\d+\S*", first) and imported == "[]"


def test_version_is_the_installed_one():
    from importlib import metadata

    result = invoke("--version")
    assert result.exit_code == 0 and result.stdout == f"forcerl {metadata.version('forcerl')}\n"


def test_plain_forcerl_prints_the_help_and_no_error_line():
    result = invoke()
    assert result.exit_code == 2  # click's convention: no command given is a usage error
    assert "Usage: forcerl" in result.stderr and "train" in result.stderr
    assert "error" not in result.stderr and result.stdout == ""


def test_a_mistyped_command_gets_a_suggestion():
    result = invoke("trian", "fast")
    assert result.exit_code == 2 and len(result.stderr.strip().splitlines()) == 1
    assert "Did you mean 'train'?" in result.stderr


def test_every_preset_is_listed_in_the_help():
    names = [p.stem for p in (Path(__file__).parents[1] / "forcerl_cli" / "presets")
             .glob("*.yaml")]
    assert sorted(names) == preset_names() and len(names) >= 5
    for name in ("train", "validate", "study", "sweep"):
        shown = squeezed(invoke(name, "--help").stdout)
        for preset in names:
            assert re.search(rf"[:,(]{re.escape(preset)}[,;)]", shown), (name, preset)


def test_a_missing_experiment_lists_every_preset(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    result = invoke("validate", "fsat")
    assert result.exit_code == 2 and len(result.stderr.strip().splitlines()) == 1
    for preset in preset_names():
        assert preset in result.stderr


@pytest.fixture
def short_sweep(tmp_path, monkeypatch):
    """A sweep of two keys over an experiment whose trials take a fraction of a second."""
    monkeypatch.chdir(tmp_path)
    exp = tmp_path / "short.yaml"
    exp.write_text("name: short\nlearning: {state: tool_position, success_bonus: 20}\n"
                   "simulation: {step_duration: 0.5}\n"
                   "episodes: {count: 20, steps: 4}\nevaluation: {starts: 4, duration: 2.0}\n")
    space = tmp_path / "space.yaml"
    space.write_text("learning.alpha: {low: 0.1, high: 0.5}\n"
                     "episodes.count: {low: 10, high: 20, step: 10}\n")
    return exp, space


@pytest.mark.slow
def test_sweep_warns_that_the_space_replaces_an_override(short_sweep):
    pytest.importorskip("optuna")
    exp, space = short_sweep
    r = invoke("sweep", exp, "episodes.count=200", "learning.gamma=0.8", "--space", space,
               "--trials", 1, "--seeds", 0, "-q")
    assert r.exit_code == 0, r.output
    warnings = [ln for ln in r.stderr.splitlines() if ln.startswith("warning: ")]
    assert warnings == [f"warning: the space {space} searches episodes.count: each trial's "
                        "value replaces the override episodes.count=200"]


@pytest.mark.parametrize("word,suggestion", [("shwo", "show"), ("bets", "best"),
                                             ("fsat", "fast")])
def test_sweep_mistyped_word_gets_a_suggestion(tmp_path, monkeypatch, word, suggestion):
    pytest.importorskip("optuna")
    monkeypatch.chdir(tmp_path)
    r = invoke("sweep", word, "NAME")
    assert r.exit_code == 2 and len(r.stderr.strip().splitlines()) == 1, r.output
    assert f"did you mean '{suggestion}'?" in r.stderr and "--space" not in r.stderr
    missing = invoke("sweep", "nosuch.yaml", "--space", "space.yaml")
    assert missing.exit_code == 2 and "nosuch.yaml: no such experiment file" in missing.stderr


def one_error_line(result):
    """The one ``error: ...`` line on stderr of a command that exited 2 (asserted)."""
    lines = result.stderr.strip().splitlines()
    assert result.exit_code == 2 and len(lines) == 1, result.output
    assert lines[0].startswith("error: "), result.stderr
    return lines[0]


def warnings_of(result):
    return [ln for ln in result.stderr.splitlines() if ln.startswith("warning: ")]


def test_trace_episodes_past_the_session_are_named(tiny, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    r = invoke("train", tiny, "-n", 10, "--trace-episodes", "2,20,30-40,every:11,last", "-q")
    assert r.exit_code == 0, r.output
    assert warnings_of(r) == ["warning: --trace-episodes 2,20,30-40,every:11,last: this "
                              "session trains episodes 1-10; nothing traced for 20, 30-40, "
                              "every:11"]
    run = next((tmp_path / "runs" / "tiny").iterdir())
    from forcerl_cli.io.mcap_reader import read_trace

    assert read_trace(run / "train.mcap").count("/train/sim") > 0  # 2 and 10 (last) traced
    resumed = invoke("resume", run, "-n", 5, "--trace-episodes", "3,12", "-q")
    assert resumed.exit_code == 0, resumed.output
    assert warnings_of(resumed) == ["warning: --trace-episodes 3,12: this session trains "
                                    "episodes 11-15; nothing traced for 3"]
    quiet = invoke("resume", run, "-n", 5, "--trace-episodes", "16-20,last", "-q")
    assert quiet.exit_code == 0 and warnings_of(quiet) == []


@pytest.mark.slow
def test_trace_episodes_without_a_trace_are_named(tiny, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    r = invoke("train", tiny, "--no-trace", "--trace-episodes", "1", "-q")
    assert r.exit_code == 0 and warnings_of(r) == [
        "warning: --trace-episodes 1: --no-trace writes no train.mcap; nothing traced"]
    group = invoke("train", tiny, "-n", 5, "--seeds", "0-1", "--trace-episodes", "9", "-q")
    assert group.exit_code == 0 and warnings_of(group) == [
        "warning: --trace-episodes 9: this session trains episodes 1-5; nothing traced for 9"]


def test_evaluate_trace_beyond_the_starts_is_refused(tiny, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert invoke("train", tiny, "-n", 5, "-q", "--no-trace").exit_code == 0
    run = next((tmp_path / "runs" / "tiny").iterdir())
    r = invoke("evaluate", run, "--starts", 4, "--trace", "1,500")
    assert r.exit_code == 2 and r.stderr == ("error: --trace 1,500: this evaluation has 4 "
                                             "starts (indices 0 to 3); nothing to trace at "
                                             "500\n")
    assert not (run / "eval").exists()
    one = invoke("evaluate", run, "--start", "1,1", "--trace", "2")
    assert one.exit_code == 2 and "has 1 start (indices 0 to 0)" in one.stderr
    ok = invoke("evaluate", run, "--starts", 4, "--trace", "3")
    assert ok.exit_code == 0 and "trace: " in ok.stdout


def test_evaluate_names_what_it_was_given_instead_of_a_run(tiny, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert one_error_line(invoke("evaluate", tiny)) == (
        f"error: {tiny}: an experiment file, not a run folder; evaluate a baseline policy on "
        f"it with --experiment {tiny}, or train it first (forcerl train {tiny})")
    assert "fast is a built-in preset" in one_error_line(invoke("evaluate", "fast"))
    assert invoke("train", tiny, "-n", 2, "-q", "--no-trace").exit_code == 0
    run = next((tmp_path / "runs" / "tiny").iterdir())
    line = one_error_line(invoke("evaluate", run / "qtable.npz"))
    assert line.endswith(f"a file, not a run folder; give the run folder that holds it, {run}")
    assert invoke("evaluate", "--experiment", tiny, "--starts", 2).exit_code == 0


@pytest.mark.slow
def test_an_sb3_run_speaks_of_its_model(tmp_path, monkeypatch):
    pytest.importorskip("stable_baselines3")
    monkeypatch.chdir(tmp_path)
    r = invoke("train", "fast", "learning.algorithm=dqn", "-n", 6, "sb3.learning_starts=10",
               "sb3.buffer_size=500", "evaluation.starts=2", "--trace-episodes", "1", "-q")
    assert r.exit_code == 0, r.output
    assert warnings_of(r) == ["warning: --trace-episodes 1: an SB3 run writes no train.mcap; "
                              "nothing traced"]
    run = next((tmp_path / "runs" / "fast").iterdir())
    ev = invoke("evaluate", run, "--starts", 2)
    assert ev.exit_code == 0, ev.output
    assert "DQN model after episode 6 (the run's last checkpoint)" in ev.stdout
    assert "Q-table" not in ev.stdout


def test_replay_of_a_checkpoint_says_it_is_no_trace(tiny, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert invoke("train", tiny, "-n", 2, "-q").exit_code == 0
    run = next((tmp_path / "runs" / "tiny").iterdir())
    assert one_error_line(invoke("replay", run / "qtable.npz")) == (
        f"error: {run / 'qtable.npz'}: a checkpoint (the Q-table), not a trace; forcerl replay "
        "reads the train*.mcap that forcerl train writes (--trace, on by default) and the "
        f"eval.mcap of forcerl evaluate; replay this run with: forcerl replay {run}")
    rrd = tmp_path / "x.rrd"
    rrd.write_bytes(b"RRF2\x00\x00\x00\x00")
    assert one_error_line(invoke("replay", rrd)).endswith(
        f"a Rerun recording, not a trace; open it with: rerun {rrd}")
    assert "not an MCAP trace" in one_error_line(invoke("replay", tiny))


def test_cold_cache_detection(tmp_path, monkeypatch):
    """An empty numba cache is cold; an index stamped with another kernels.py is too; one
    stamped with this kernels.py (numba's freshness stamp) is warm."""
    import hashlib

    from forcerl_cli.sim import kernel_cache

    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path))
    monkeypatch.delenv("NUMBA_DISABLE_JIT", raising=False)
    folder = kernel_cache.cache_dir()
    assert folder.parent == tmp_path and folder.name.startswith("sim_")
    assert kernel_cache.is_cold()
    folder.mkdir()
    (folder / "kernels.train_episodes-1.py311.nbi").write_bytes(b"\x80\x05" + b"x" * 32)
    assert kernel_cache.is_cold()
    stamp = hashlib.sha256(kernel_cache.KERNELS.read_bytes()).digest()
    (folder / "kernels.train_episodes-2.py311.nbi").write_bytes(b"\x80\x05C " + stamp)
    assert not kernel_cache.is_cold()
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path / "empty"))
    assert kernel_cache.is_cold()
    monkeypatch.setenv("NUMBA_DISABLE_JIT", "1")
    assert not kernel_cache.is_cold()  # nothing compiles


@pytest.mark.slow
def test_first_run_notice_on_a_cold_cache_only(tiny, tmp_path):
    """Two first runs (each with its own empty numba cache, about 10 s of compiling each)."""
    import os
    import subprocess
    import sys

    from forcerl_cli.sim.kernel_cache import NOTICE

    def run(cache, *extra):
        env = dict(os.environ, RERUN="off", NUMBA_CACHE_DIR=str(tmp_path / cache))
        env.pop("NUMBA_DISABLE_JIT", None)
        args = ["train", str(tiny), "-n", "3", "--runs-dir", str(tmp_path / "runs"), *extra]
        return subprocess.run([sys.executable, "-m", "forcerl_cli", *args], env=env,
                              capture_output=True, text=True, timeout=300)

    cold = run("a")
    assert cold.returncode == 0, cold.stderr
    assert cold.stderr.splitlines().count(NOTICE) == 1  # a line of its own, once
    warm = run("a")
    assert warm.returncode == 0 and NOTICE not in warm.stderr
    quiet = run("b", "-q")
    assert quiet.returncode == 0 and quiet.stderr == ""
