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
