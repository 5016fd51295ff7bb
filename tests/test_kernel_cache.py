"""The numba cache cannot go stale: numba keys a cached kernel on the bytes of
``sim/kernels.py`` alone, so a constant that a kernel compiles in from another module
(``layouts``, ``contact``, ``model``) must change that file.  ``kernels.COMPILED_IN`` is the
digest of every such constant, and the module refuses to import while it is stale."""

import ast
import hashlib
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from forcerl_cli.sim import kernels

PKG = Path(kernels.__file__).resolve().parents[1]


def test_the_digest_is_current():
    assert kernels.compiled_in_digest() == kernels.COMPILED_IN


def test_every_constant_imported_into_the_kernels_is_in_the_digest():
    """Each upper-case name that kernels.py imports from a forcerl module is digested (a
    name left out could change without invalidating the cache)."""
    tree = ast.parse(Path(kernels.__file__).read_text())
    imported = {a.asname or a.name for node in tree.body if isinstance(node, ast.ImportFrom)
                and (node.module or "").startswith("forcerl_cli") for a in node.names}
    constants = {n for n in imported if n.isupper()}
    assert {"WALL_SLIP", "COULOMB_SMOOTHING", "L_Q1", "EV_FX"} <= constants
    for name in constants:
        value = getattr(kernels, name)
        try:  # the digest reads the module's globals: perturb one and recompute
            setattr(kernels, name, (value, "changed"))
            assert kernels.compiled_in_digest() != kernels.COMPILED_IN, name
        finally:
            setattr(kernels, name, value)
    assert kernels.compiled_in_digest() == kernels.COMPILED_IN


def _import_kernels(root: Path, cache: Path) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(root), NUMBA_CACHE_DIR=str(cache))
    code = ("import forcerl_cli.sim.kernels as k, forcerl_cli.sim.kernel_cache as c; "
            "print(k.__file__, c.is_cold())")
    return subprocess.run([sys.executable, "-c", code], env=env, cwd=root,
                          capture_output=True, text=True, timeout=120)


@pytest.mark.slow
def test_a_constant_changed_in_another_module_invalidates_the_cache(tmp_path):
    """In a copy of the package: a changed wall constant makes the kernels refuse to import,
    naming the new digest; writing it into kernels.py changes numba's source stamp of the
    file (SHA-256 of its bytes), so no kernel cached before is loaded again."""
    root = tmp_path / "tree"
    shutil.copytree(PKG, root / "forcerl_cli",
                    ignore=shutil.ignore_patterns("__pycache__", "*.nbi", "*.nbc"))
    contact = root / "forcerl_cli" / "sim" / "contact.py"
    text, n = re.subn(r"^WALL_SLIP = .*$", "WALL_SLIP = 0.123456", contact.read_text(),
                      count=1, flags=re.M)
    assert n == 1
    contact.write_text(text)
    res = _import_kernels(root, tmp_path / "cache")
    assert res.returncode != 0
    last = res.stderr.strip().splitlines()[-1]
    assert "a constant compiled into the kernels changed" in last, res.stderr
    new = re.search(r"set COMPILED_IN = '([0-9a-f]{16})'", last).group(1)
    assert new != kernels.COMPILED_IN
    source = root / "forcerl_cli" / "sim" / "kernels.py"
    before = hashlib.sha256(source.read_bytes()).digest()
    source.write_text(source.read_text().replace(
        f'COMPILED_IN = "{kernels.COMPILED_IN}"', f'COMPILED_IN = "{new}"', 1))
    assert hashlib.sha256(source.read_bytes()).digest() != before  # numba's stamp moved
    res = _import_kernels(root, tmp_path / "cache")
    assert res.returncode == 0, res.stderr
    assert res.stdout.split()[0].startswith(str(root))  # the copy, not the installed tree

