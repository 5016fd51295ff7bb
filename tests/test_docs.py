"""The documentation runs: every example in README.md and docs/ is executed or checked.

- ```python blocks run (Sybil), each in a fresh namespace (an example defines what it uses),
  in a scratch folder that holds the repository's ``experiments/`` and ``benchmarks/``; a
  UserWarning fails them; those that import torch are marked slow;
- ```sh blocks are commands, ```console blocks ``$ command`` lines followed by their output:
  each ``forcerl ...`` command must parse against the real command tree (arguments, options,
  their types and checks; nothing runs), and the experiment and overrides of ``train`` and
  ``validate`` must load; ``python FILE`` and ``bash FILE`` name a file of the repository,
  ``python -m MODULE`` an importable module, ``pip install -e '.[EXTRA]'`` extras of
  pyproject.toml; a console block that shows ``error:`` lines is run as typed and must print
  exactly those lines;
- ```yaml blocks load with the project's YAML loader, and one that quotes a search space of
  ``experiments/spaces/`` is valid and quotes that file's lines;
- ```text blocks are samples and are not checked; a fence with any other language, or an
  indented code block (which would escape these checks), is an error.

Beside the examples: links and anchors resolve, commands named in prose exist with their
options, docs/architecture.md names every module and the layer contract, every presets table
lists every preset, and README's tested versions are pyproject.toml's bounds.
"""

from __future__ import annotations

import os
import re
import shlex
import subprocess
import sys
import tomllib
from collections.abc import Iterator
from importlib.util import find_spec
from pathlib import Path
from unittest import mock

import pytest
from clirun import ENV
from sybil import Document, Example, Region
from sybil.parsers.markdown import CodeBlockParser, PythonCodeBlockParser
from sybil.parsers.markdown.lexers import RawFencedCodeBlockLexer

ROOT = Path(__file__).resolve().parent.parent
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]
LANGUAGES = {"python", "sh", "console", "yaml", "text"}
OTHER_PROGRAMS = {"rerun", "optuna-dashboard", "tensorboard", "printf"}
"""programs a shell example may name that are not forcerl's (not checked)"""


def _shell_commands(source: str) -> Iterator[list[str]]:
    """The commands of a shell snippet: continuation lines joined, comments dropped, split
    at ``&&``, ``||`` and ``;``."""
    for line in source.replace("\\\n", " ").splitlines():
        lexer = shlex.shlex(line, posix=True, punctuation_chars=";&|")
        lexer.whitespace_split = True
        lexer.commenters = "#"
        command: list[str] = []
        for token in lexer:
            if token in {"&&", "||", ";"}:
                if command:
                    yield command
                command = []
            else:
                command.append(token)
        if command:
            yield command


def parse_forcerl(argv: list[str], load: bool = True) -> None:
    """Parse ``forcerl ARGV`` against the command tree without running the command; the
    experiment of ``train`` and ``validate`` is loaded too, unless not ``load``."""
    import typer
    from typer.main import get_command

    from forcerl_cli.cli.main import app

    group = get_command(app)
    with mock.patch.dict(os.environ):  # an option's callback may set a variable
        try:
            ctx = group.make_context("forcerl", list(argv))
            rest = [*ctx._protected_args, *ctx.args]
            if not rest:
                return
            name, command, args = group.resolve_command(ctx, rest)
            assert command is not None, f"forcerl {argv}: no command {rest[0]!r}"
            sub = command.make_context(name, args, parent=ctx)
            if load and name in {"train", "validate"}:
                _load_experiment(sub.params["args"])
        except typer.Exit as done:  # --help, --version
            assert done.exit_code == 0, f"forcerl {shlex.join(argv)}: exit {done.exit_code}"


def _load_experiment(args: list[str] | None) -> None:
    """The experiment and overrides of ``train``/``validate`` load (a file that an earlier
    command of the example writes, such as ``sweep best``'s, is only parsed)."""
    from forcerl_cli import load_experiment
    from forcerl_cli.cli.common import split_experiment_args
    from forcerl_cli.config import preset_names

    experiment, overrides = split_experiment_args(args)
    if experiment is None or experiment in preset_names() or (ROOT / experiment).is_file():
        load_experiment(experiment if experiment is None or experiment in preset_names()
                        else ROOT / experiment, overrides)


def check_command(argv: list[str], load: bool = True) -> None:
    """One shell command of an example: forcerl's parse; the others name what exists."""
    program, *args = argv
    if program == "forcerl":
        parse_forcerl(args, load)
    elif program == "python":
        if args[:1] == ["-m"]:
            assert find_spec(args[1]) is not None, f"python -m {args[1]}: no such module"
        else:
            assert (ROOT / args[0]).is_file(), f"python {args[0]}: no such file"
    elif program == "bash":
        assert (ROOT / args[0]).is_file(), f"bash {args[0]}: no such file"
    elif program == "pip":
        extras = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"][
            "optional-dependencies"]
        for arg in args:
            if m := re.fullmatch(r"\.\[(.*)\]", arg):
                unknown = set(m.group(1).split(",")) - set(extras)
                assert not unknown, f"pip install: no extra {sorted(unknown)} in pyproject.toml"
    else:
        assert program in OTHER_PROGRAMS, f"unknown program {program!r} in a shell example"


def check_sh(example: Example) -> None:
    for argv in _shell_commands(example.parsed):
        check_command(argv)


def _session(source: str) -> Iterator[tuple[str, list[str]]]:
    """The ``$ command`` lines of a console block, each with the output lines after it."""
    command = None
    output: list[str] = []
    for line in source.splitlines():
        if line.startswith("$ "):
            if command is not None:
                yield command, output
            command, output = line[2:], []
        elif command is not None:
            output.append(line)
    if command is not None:
        yield command, output


RUN_AS_TYPED = f'forcerl() {{ "{sys.executable}" -m forcerl_cli "$@"; }}\n'
"""a bash prelude: ``forcerl`` as installed, from this interpreter"""


def check_console(example: Example) -> None:
    """Every command is checked like a sh block's. A block that shows ``error:`` lines is a
    session run as typed, in order: each command must exit 0 and print no error, or exit 2
    and print exactly its documented ``error:`` lines on stderr."""
    session = list(_session(example.parsed))
    assert session, "a console block without a $ command: fence it as text"
    run = any(out.startswith("error:") for _, output in session for out in output)
    for command, _ in session:
        for argv in _shell_commands(command):
            check_command(argv, load=not run)  # a documented error is checked by running it
    if not run:
        return
    for command, output in session:
        errors = [out for out in output if out.startswith("error:")]
        res = subprocess.run(["bash", "-c", RUN_AS_TYPED + command], env=ENV, text=True,
                             capture_output=True, timeout=120)
        assert res.returncode == (2 if errors else 0), (command, res.returncode, res.stderr)
        assert res.stderr.splitlines() == errors, command


SPACE_HEADER = re.compile(
    r"# (?:from )?(experiments/spaces/\S+\.yaml)(?:, for: forcerl sweep (.*))?")


def check_yaml(example: Example) -> None:
    """A YAML example loads. One headed ``# [from] experiments/spaces/FILE.yaml[, for:
    forcerl sweep EXPERIMENT [key=value ...] ...]`` is a valid search space for that
    experiment (default ``fast``), and each of its lines is one of that file's."""
    from forcerl_cli import load_experiment, safe_yaml
    from forcerl_cli.experiments.space import parse_space

    data = safe_yaml.loads(example.parsed, "a YAML example")
    if m := SPACE_HEADER.fullmatch(example.parsed.splitlines()[0]):
        words = [w for w in (m.group(2) or "fast").split() if w != "..."]
        overrides = [w for w in words[1:] if "=" in w]
        base = load_experiment(words[0], overrides).to_mapping()
        parse_space(data, base, m.group(1))
        shipped = (ROOT / m.group(1)).read_text().splitlines()
        for line in example.parsed.splitlines()[1:]:
            entry = line.split("#")[0].rstrip()
            assert entry in shipped, f"{m.group(1)} has no line {entry!r}"


def refuse_language(example: Example) -> None:
    raise AssertionError(f"a code block in {example.region.lexemes['arguments']!r}: "
                         f"fence it as one of {sorted(LANGUAGES)}")


class AnyOtherLanguage:
    """Every fenced block whose language is none of LANGUAGES, a bare fence included."""

    lexer = RawFencedCodeBlockLexer(re.compile(r"(?P<arguments>[^\n]*)$\n", re.MULTILINE))

    def __call__(self, document: Document) -> Iterator[Region]:
        for region in self.lexer(document):
            if region.lexemes["arguments"].strip() not in LANGUAGES:
                region.parsed = region.lexemes["source"]
                region.evaluator = refuse_language
                yield region


PARSERS = [
    PythonCodeBlockParser(),
    CodeBlockParser("sh", check_sh),
    CodeBlockParser("console", check_console),
    CodeBlockParser("yaml", check_yaml),
    AnyOtherLanguage(),
]


NEEDS_TORCH = re.compile(r"stable_baselines3|learning\.algorithm=(dqn|ppo|a2c|sac|td3)")
"""an example that imports torch (training SB3, or checking an SB3 learner's keys): slow"""


def _examples() -> Iterator[pytest.param]:
    for page in PAGES:
        for example in Document.parse(str(page), *PARSERS):
            name = f"{page.relative_to(ROOT)}:{example.line}"
            slow = NEEDS_TORCH.search(str(example.parsed)) is not None
            yield pytest.param(example, id=name, marks=[pytest.mark.slow] if slow else [])


@pytest.fixture
def scratch(tmp_path, monkeypatch):
    """A scratch working folder holding the repository's experiments and benchmarks."""
    for name in ("experiments", "benchmarks"):
        (tmp_path / name).symlink_to(ROOT / name)
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("RERUN", "off")
    return tmp_path


@pytest.mark.filterwarnings("error::UserWarning")  # a warning says the example is off
@pytest.mark.parametrize("example", list(_examples()))
def test_example(example: Example, scratch) -> None:
    example.namespace.clear()  # self-contained: nothing carries over from an earlier block
    example.evaluate()


def _indented_code(text: str) -> Iterator[int]:
    """Line numbers of indented code blocks: four or more spaces after a blank line, outside
    fences and not continuing a list item."""
    in_fence = False
    in_list = False
    previous = ""
    for number, line in enumerate(text.splitlines(), 1):
        if line.lstrip().startswith(("```", "~~~")):
            in_fence = not in_fence
        elif not in_fence:
            if re.match(r"\s*([-*+]|\d+[.)])\s", line):
                in_list = True
            elif line and not line[0].isspace():
                in_list = False
            if line.startswith("    ") and not previous.strip() and not in_list:
                yield number
        previous = line


@pytest.mark.parametrize("page", PAGES, ids=[str(p.relative_to(ROOT)) for p in PAGES])
def test_no_indented_code(page: Path) -> None:
    lines = list(_indented_code(page.read_text()))
    assert not lines, f"{page.name}: indented code at lines {lines}; fence it with a language"


def _slug(heading: str) -> str:
    """GitHub's anchor of a heading."""
    text = re.sub(r"[^\w\- ]", "", heading.strip().lower().replace("`", ""))
    return text.replace(" ", "-")


LINK = re.compile(r"\]\(([^)\s]+)\)")


@pytest.mark.parametrize("page", PAGES, ids=[str(p.relative_to(ROOT)) for p in PAGES])
def test_links_resolve(page: Path) -> None:
    """Every relative link and image of a page names a file of the repository, and an
    anchor names a heading of its page."""
    broken = []
    for target in LINK.findall(page.read_text()):
        if re.match(r"[a-z]+://", target):
            continue
        path, _, anchor = target.partition("#")
        file = (page.parent / path).resolve() if path else page
        if not file.exists():
            broken.append(target)
        elif anchor and file.suffix == ".md":
            headings = re.findall(r"^#+ (.*)$", file.read_text(), re.M)
            if anchor not in {_slug(h) for h in headings}:
                broken.append(target)
    assert not broken, f"{page.name}: broken links {broken}"


ARCHITECTURE = ROOT / "docs" / "architecture.md"
PACKAGE = ROOT / "forcerl_cli"


def test_architecture_names_every_module() -> None:
    """docs/architecture.md names every module of forcerl_cli/ (the subpackages' __init__.py
    by their folder) and no module that does not exist."""
    modules = {p.relative_to(PACKAGE).as_posix() for p in PACKAGE.rglob("*.py")
               if p.name != "__init__.py" or p.parent == PACKAGE}
    packages = {p.parent.relative_to(PACKAGE).as_posix() + "/"
                for p in PACKAGE.glob("*/__init__.py")}
    text = ARCHITECTURE.read_text()
    named = {m for m in re.findall(r"`([\w/]+\.py)`", text) if not m.startswith("tests/")}
    named_packages = set(re.findall(r"`(\w+/)`", text))
    assert sorted(modules - named) == [], "modules missing from docs/architecture.md"
    assert sorted(named - modules) == [], "docs/architecture.md names modules that do not exist"
    assert sorted(packages - named_packages) == [], "packages missing from docs/architecture.md"
    assert sorted(named_packages - packages) == [], "docs/architecture.md names no such package"


def test_architecture_layers_are_the_contract() -> None:
    """The page's list of layers is the import-linter contract of pyproject.toml, in order."""
    config = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["importlinter"]
    (layers,) = [c["layers"] for c in config["contracts"]
                 if c["type"] == "layers" and "containers" not in c]
    listed = re.findall(r"^\d+\. `(forcerl_cli\.\w+)`", ARCHITECTURE.read_text(), re.M)
    assert listed == layers


def _presets_table(page: Path) -> list[str]:
    """The first column of the table under the page's ``| preset |`` header."""
    rows = page.read_text().split("| preset | what |", 1)[1].splitlines()[2:]
    names = []
    for row in rows:
        if not row.startswith("|"):
            break
        names.append(row.split("|")[1].strip().strip("`"))
    return names


@pytest.mark.parametrize("page", ["README.md", "docs/experiments.md"])
def test_every_preset_listed(page: str) -> None:
    """A presets table lists every built-in preset by name and every other experiment file
    of experiments/ by its path, and nothing else."""
    from forcerl_cli.config import preset_names

    presets = preset_names()
    files = [f"experiments/{p.name}" for p in sorted((ROOT / "experiments").glob("*.yaml"))
             if p.stem not in presets]
    assert sorted(_presets_table(ROOT / page)) == sorted(presets + files)


def test_tested_versions_are_the_bounds() -> None:
    """README's "Tested versions" table gives each dependency's bounds as pyproject.toml
    does, and leaves none of pyproject's dependencies out."""
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    reqs = [*project["dependencies"], *project["optional-dependencies"]["sb3"],
            *project["optional-dependencies"]["sweep"], *project["optional-dependencies"]["mujoco"]]
    bounds = {re.split(r"[<>=!~]", r, maxsplit=1)[0].strip(): r[len(re.split(r"[<>=!~]", r,
              maxsplit=1)[0]):].strip() for r in reqs}
    section = (ROOT / "README.md").read_text().split("## Tested versions", 1)[1]
    rows = re.findall(r"^\| `([^`]+)`[^|]* \| `([^`]+)` \|", section, re.M)
    assert dict(rows) == bounds


INLINE = re.compile(r"`(forcerl [^`]+)`")


def _options(command) -> set[str]:
    return {name for param in command.params for name in [*param.opts, *param.secondary_opts]}


@pytest.mark.parametrize("page", PAGES, ids=[str(p.relative_to(ROOT)) for p in PAGES])
def test_inline_commands_exist(page: Path) -> None:
    """Prose names commands as inline code (`forcerl sweep show`, `forcerl train --seeds`):
    each names a command of the tree, and each of its options is one of that command's."""
    from typer.main import get_command

    from forcerl_cli.cli.main import app

    group = get_command(app)
    prose = re.sub(r"^```.*?^```", "", page.read_text(), flags=re.M | re.S)
    wrong = []
    for span in INLINE.findall(prose.replace("\n", " ")):
        words = span.split()
        if words[1] in {"COMMAND", "--help", "--version"}:
            continue
        command = group.get_command(None, words[1])  # type: ignore[arg-type]
        if command is None:
            wrong.append(span)
            continue
        options = _options(command) | _options(group) | {"--help"}
        wrong += [f"{span}: {w}" for w in words[2:]
                  if w.startswith("-") and w.strip("[]").split("=")[0] not in options]
    assert not wrong, f"{page.name}: {wrong}"


@pytest.mark.parametrize("page", PAGES, ids=[str(p.relative_to(ROOT)) for p in PAGES])
def test_named_files_exist(page: Path) -> None:
    """Every file a page names as inline code (`experiments/sweep.py`, `tests/test_sb3.py`,
    `benchmarks/bench_env.py`) exists: in the repository, or as a module of forcerl_cli/."""
    missing = [name for name in re.findall(r"`((?:[\w.-]+/)*[\w-]+\.(?:py|yaml))`",
                                           page.read_text())
               if not (ROOT / name).exists() and not (PACKAGE / name).exists()
               and ("/" in name or name.endswith(".py"))]
    assert not missing, f"{page.name}: no such files {missing}"


SHORT_NAMES = {"kernels": "forcerl_cli.sim.kernels", "layouts": "forcerl_cli.sim.layouts",
               "registration": "forcerl_cli.registration", "io.outputs": "forcerl_cli.io.outputs",
               "sim.compiled": "forcerl_cli.sim.compiled"}
"""modules that pages name by a short name before a dotted attribute (`kernels.env_step`)"""


@pytest.mark.parametrize("page", PAGES, ids=[str(p.relative_to(ROOT)) for p in PAGES])
def test_named_attributes_exist(page: Path) -> None:
    """Every `kernels.NAME`, `layouts.NAME` (and the like) a page names exists."""
    import importlib

    short = "|".join(re.escape(k) for k in SHORT_NAMES)
    missing = []
    for module, attr in re.findall(rf"`({short})\.([A-Za-z_]\w*)", page.read_text()):
        if attr != "py" and not hasattr(importlib.import_module(SHORT_NAMES[module]), attr):
            missing.append(f"{module}.{attr}")
    assert not missing, f"{page.name}: no such names {missing}"
