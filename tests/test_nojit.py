"""The kernel-vs-reference tests once more with ``NUMBA_DISABLE_JIT=1``: the kernels run as
plain Python, so the reference comparison also covers the source line by line (and the
kernels stay debuggable with pdb)."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
KERNEL_TESTS = ["tests/test_kernels.py",
                "tests/test_evaluate.py::test_regulator_kernel_matches_reference"]


@pytest.mark.slow
def test_kernel_tests_pass_without_jit():
    env = dict(os.environ, NUMBA_DISABLE_JIT="1", PYTHONPATH=str(ROOT))
    out = subprocess.run([sys.executable, "-m", "pytest", "-o", "addopts=", "-q", "-p",
                          "no:cacheprovider", *KERNEL_TESTS], cwd=ROOT, env=env,
                         capture_output=True, text=True)
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-2000:]
    assert " passed" in out.stdout and "skipped" not in out.stdout
