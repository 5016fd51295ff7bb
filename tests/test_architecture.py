"""The package's contracts (pyproject.toml, [tool.importlinter]) hold: physics imports nothing
of learning, IO, evaluation or the CLI; the layers name every module; no package has an
import cycle; only ``sim.compiled``, the envs and ``rl.learning`` import the kernels; only
``kernels`` imports numba."""

import ast
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

PKG = Path(__file__).resolve().parents[1] / "forcerl_cli"
KERNEL_IMPORTERS = ["envs/vector.py", "envs/wallpush.py", "rl/learning.py", "sim/compiled.py",
                    "sim/mujoco_engine.py", "sim/mujoco_kernels.py"]
"""the modules that may import ``sim.kernels`` (the ``forbidden`` contract says the same)"""


def _contracts() -> list[dict]:
    toml = tomllib.loads((PKG.parent / "pyproject.toml").read_text())
    return toml["tool"]["importlinter"]["contracts"]


def _imports(path: Path) -> list[str]:
    """The modules ``path`` imports (``from a import b`` gives ``a`` and ``a.b``)."""
    names = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names += [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module:
            names += [node.module] + [f"{node.module}.{a.name}" for a in node.names]
    return names


def test_layers_contract_kept():
    out = subprocess.run([sys.executable, "-c",
                          "import sys; from importlinter.cli import lint_imports; "
                          "sys.exit(lint_imports())"],
                         cwd=PKG.parent, capture_output=True, text=True)
    assert out.returncode == 0, out.stdout[-2000:] + out.stderr[-2000:]
    assert "BROKEN" not in out.stdout


def test_only_kernels_imports_numba():
    importers = [path.relative_to(PKG).as_posix() for path in PKG.rglob("*.py")
                 if any(n == "numba" or n.startswith("numba.") for n in _imports(path))]
    assert sorted(set(importers)) == ["sim/kernels.py", "sim/mujoco_kernels.py",
                                      "sim/sharing.py", "sim/spatial_kernels.py"]


def test_only_the_compiled_face_the_envs_and_training_import_the_kernels():
    importers = [path.relative_to(PKG).as_posix() for path in PKG.rglob("*.py")
                 if "forcerl_cli.sim.kernels" in _imports(path)]
    assert sorted(set(importers) - {"sim/kernels.py"}) == KERNEL_IMPORTERS
    forbidden = next(c for c in _contracts() if c["type"] == "forbidden"
                     and c["forbidden_modules"] == ["forcerl_cli.sim.kernels"])
    allowed = {p.removesuffix(".py").replace("/", ".") for p in KERNEL_IMPORTERS}
    for source in forbidden["source_modules"]:
        assert not any(f"forcerl_cli.{a}".startswith(source) for a in allowed), source


def test_the_layers_name_every_module_and_cycles_are_forbidden():
    """Every top-level module and package sits on a layer, every module of ``sim`` on one
    of its inner layers (``exhaustive``), and ``acyclic_siblings`` covers the package."""
    contracts = _contracts()
    top = next(c for c in contracts if c["type"] == "layers" and "containers" not in c)
    listed = {m.strip().removeprefix("forcerl_cli.") for line in top["layers"]
              for m in line.split("|")}
    modules = {p.stem for p in PKG.glob("*.py") if not p.stem.startswith("__")}
    modules |= {p.parent.name for p in PKG.glob("*/__init__.py")}
    assert modules - listed == set()
    inner = [c for c in contracts if c.get("containers") == ["forcerl_cli.sim"]]
    assert inner and inner[0]["exhaustive"] is True
    assert any(c["type"] == "acyclic_siblings" and c["ancestors"] == ["forcerl_cli"]
               for c in contracts)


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
