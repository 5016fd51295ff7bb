"""Running forcerl commands as a user types them: in the test process (``invoke``) or as
their own process (``cli``)."""

import os
import subprocess
import sys
import time

from typer.testing import CliRunner

from forcerl_cli.cli.main import app

runner = CliRunner()


def invoke(*args):
    """``forcerl ARGS...`` (each argument turned into text); a click ``Result``."""
    return runner.invoke(app, [str(a) for a in args])


ENV = dict(os.environ, RERUN="off")
"""the environment of a command run as its own process (no Rerun viewer)"""


def cli(*args, cwd, timeout=180):
    """``forcerl ARGS...`` as its own process in ``cwd``; a ``CompletedProcess`` with text."""
    return subprocess.run([sys.executable, "-m", "forcerl_cli", *map(str, args)], cwd=cwd,
                          env=ENV, capture_output=True, text=True, timeout=timeout)


def one_error_line(res):
    """The one ``error: ...`` line on stderr of a command that exited 2 (asserted)."""
    lines = res.stderr.strip().splitlines()
    assert res.returncode == 2, (res.returncode, res.stderr)
    assert len(lines) == 1 and lines[0].startswith("error: "), res.stderr
    return lines[0]


def spawn(*args, cwd):
    """``forcerl ARGS...`` started as its own process in ``cwd`` (a ``Popen``, text pipes)."""
    return subprocess.Popen([sys.executable, "-m", "forcerl_cli", *map(str, args)], cwd=cwd,
                            env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def wait_for(pred, proc=None, timeout=90.0):
    """Poll ``pred()`` until true; fail on ``timeout`` s or when ``proc`` exits first."""
    deadline = time.monotonic() + timeout
    while not pred():
        assert time.monotonic() < deadline, "timed out"
        if proc is not None and proc.poll() is not None:
            raise AssertionError(proc.communicate())
        time.sleep(0.02)


def all_succeed(procs, timeout=600):
    """Wait for every process of ``procs`` (``Popen``, text pipes); assert each exited 0;
    their standard outputs."""
    outs = []
    for p in procs:
        out, err = p.communicate(timeout=timeout)
        assert p.returncode == 0, err
        outs.append(out)
    return outs
