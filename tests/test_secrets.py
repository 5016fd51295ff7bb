"""No secret on disk or on stderr: a storage URL's password, in either
form (``user:password@host`` and ``?password=``), never reaches command.txt, group.json,
a ``.lock``, a study's files or an error line.  The sweeps and studies run on a real
PostgreSQL server (trust authentication: any password is accepted and must be hidden)."""

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
from clirun import cli, one_error_line
from pgserver import available, postgres_server

from forcerl_cli.errors import redact

SECRET = "Hunter2-s3cr3t"
EXPERIMENT = ("name: short\nlearning: {state: tool_position, success_bonus: 20, "
              "epsilon_decay: 0.01, epsilon_min: 0.2, terminal: absorb}\n"
              "wall: {side_walls: true}\nsimulation: {step_duration: 0.5}\n"
              "episodes: {count: 20, steps: 4}\nevaluation: {starts: 4, duration: 2.0}\n")
ENV = dict(os.environ, RERUN="off", PYTHONPATH=str(Path(__file__).resolve().parents[1]))


@pytest.mark.parametrize("url, shown", [
    ("postgresql://u:pw@h:5432/db", "postgresql://u@h:5432/db"),
    ("postgresql://u@h/db?password=pw&sslmode=require",
     "postgresql://u@h/db?password=***&sslmode=require"),
    ("postgresql://u@h/db?sslmode=require&PASSWORD=pw", "postgresql://u@h/db?sslmode=require"
     "&PASSWORD=***"),
    ("mysql+pymysql://root:p@w:rd@localhost/x", "mysql+pymysql://root@localhost/x"),
    ("postgresql://:pw@h/db", "postgresql://@h/db"),
    ("sqlite:///runs/x:y/sweep.db", "sqlite:///runs/x:y/sweep.db"),
    ("journal:runs/sweep.log", "journal:runs/sweep.log"),
    ("postgresql://u@h/db", "postgresql://u@h/db"),
])
def test_redact_every_url_form(url, shown):
    assert redact(url) == shown
    assert redact(f"forcerl sweep x --storage {url} -q") == f"forcerl sweep x --storage {shown} -q"


def _with_password(url, form):
    if form == "userinfo":
        return url.replace("forcerl@", f"forcerl:{SECRET}@")
    return url + f"?password={SECRET}"


def _no_secret_under(root):
    for f in Path(root).rglob("*"):
        if f.is_file() and not f.name.endswith((".db", ".npz")):
            assert SECRET.encode() not in f.read_bytes(), f


@pytest.fixture(scope="module")
def pg_url():
    if not available():
        pytest.skip("PostgreSQL binaries not found")
    with postgres_server("secrets") as url:
        yield url


@pytest.mark.slow
@pytest.mark.parametrize("form", ["userinfo", "query"])
def test_a_sweep_writes_and_prints_no_password(tmp_path, pg_url, form):
    (tmp_path / "short.yaml").write_text(EXPERIMENT)
    (tmp_path / "space.yaml").write_text("learning.success_bonus: {low: 1.0, high: 40.0}\n")
    url = _with_password(pg_url, form)
    res = cli("sweep", "short.yaml", "--space", "space.yaml", "--storage", url,
              "--study-name", f"s-{form}", "--trials", 2, "--seeds", "0-1", "--rung", 10,
              "--rung-starts", 4, cwd=tmp_path, timeout=300)
    assert res.returncode == 0, res.stderr
    assert SECRET not in res.stdout + res.stderr
    groups = list(tmp_path.glob("runs/sweeps/*/trials/*/group.json"))
    commands = list(tmp_path.glob("runs/sweeps/*/trials/*/s*/command.txt"))
    assert len(groups) == 2 and len(commands) == 4
    assert "postgresql://forcerl" in commands[0].read_text()
    _no_secret_under(tmp_path)


@pytest.mark.slow
def test_a_study_cell_lock_and_files_hold_no_password(tmp_path, pg_url):
    """The ``.lock`` of a cell is read while the cell trains, then every file after."""
    url = _with_password(pg_url, "query")
    proc = subprocess.Popen(
        [sys.executable, "-m", "forcerl_cli", "study", "thesis", "--seeds", "0-1",
         "--episodes", "400", "--starts", "4", "--storage", url, "--study-name", "cells"],
        cwd=tmp_path, env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    seen = 0
    while proc.poll() is None:
        for lock in tmp_path.rglob(".lock"):
            try:
                text = lock.read_bytes()
            except OSError:
                continue
            seen += bool(text)
            assert SECRET.encode() not in text, lock
        time.sleep(0.02)
    out, err = proc.communicate()
    assert proc.returncode == 0, err
    assert seen, "no cell's .lock was seen while it trained"
    assert SECRET not in out + err
    _no_secret_under(tmp_path)


@pytest.mark.parametrize("form", ["userinfo", "query"])
def test_an_unreachable_storage_error_hides_the_password(tmp_path, form):
    (tmp_path / "space.yaml").write_text("learning.alpha: {low: 0.1, high: 0.5}\n")
    url = _with_password("postgresql://forcerl@127.0.0.1:1/nowhere", form)
    res = cli("sweep", "recommended", "--space", "space.yaml", "--storage", url,
              "--trials", 1, "--seeds", 0, cwd=tmp_path)
    line = one_error_line(res)
    assert SECRET not in res.stdout + res.stderr
    assert "--storage postgresql://forcerl@127.0.0.1:1/nowhere" in line
