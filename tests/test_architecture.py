"""The package's layers (pyproject.toml, [tool.importlinter]) hold: physics imports nothing of
learning, IO, evaluation or the CLI; only ``kernels`` imports numba."""

import ast
import subprocess
import sys
from pathlib import Path

import pytest

PKG = Path(__file__).resolve().parents[1] / "forcerl_cli"


def test_layers_contract_kept():
    out = subprocess.run([sys.executable, "-c",
                          "import sys; from importlinter.cli import lint_imports; "
                          "sys.exit(lint_imports())"],
                         cwd=PKG.parent, capture_output=True, text=True)
    assert out.returncode == 0, out.stdout[-2000:] + out.stderr[-2000:]
    assert "BROKEN" not in out.stdout


def test_only_kernels_imports_numba():
    importers = []
    for path in PKG.rglob("*.py"):
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module:
                names = [node.module]
            if any(n == "numba" or n.startswith("numba.") for n in names):
                importers.append(path.relative_to(PKG).as_posix())
    assert sorted(set(importers)) == ["sim/kernels.py"]


def test_kernels_never_rebind_a_layout_name():
    """numba freezes module globals when a kernel compiles: a constant of ``layouts`` bound
    again in ``kernels.py`` (an env slot named like an episode column, say) silently changes
    what every kernel indexes."""
    import forcerl_cli.sim.layouts as layouts

    names = {n for n in dir(layouts) if n.isupper()}
    tree = ast.parse((PKG / "sim" / "kernels.py").read_text())
    rebound = set()
    for node in tree.body:
        targets = node.targets if isinstance(node, ast.Assign) else []
        for t in targets:
            for n in ast.walk(t):
                if isinstance(n, ast.Name) and n.id in names:
                    rebound.add(n.id)
    assert not rebound, sorted(rebound)


def test_kernels_leave_scipy_importable():
    """kernels skips numba's scipy BLAS check at start-up (no kernel uses BLAS): the kernels
    run without importing scipy.linalg, and a later ``import scipy.linalg`` still works."""
    pytest.importorskip("scipy")
    code = ("import sys\n"
            "from forcerl_cli import load_experiment\n"
            "from forcerl_cli.sim import kernels\n"
            "import numpy as np\n"
            "p = kernels.pack(load_experiment('fast'))\n"
            "st = np.zeros(8); st[0], st[1] = 1.0, 1.0\n"
            "kernels.learning_step(p, st, 3, None)\n"
            "assert 'scipy.linalg' not in sys.modules, 'numba imported scipy.linalg'\n"
            "import scipy.linalg\n"
            "assert scipy.linalg.det(np.eye(2)) == 1.0\n")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         cwd=Path(__file__).resolve().parents[1])
    assert res.returncode == 0, res.stderr
