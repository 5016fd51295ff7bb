"""The first-run notice: one stderr line before the numba kernels compile (without importing
numba here).

``kernels`` compiles on first use and caches the machine code (``cache=True``) in numba's
cache folder; later runs load it in a fraction of a second.  A command that wants the notice
registers how to print it (``announce_with``); ``kernels`` then calls ``announce()`` when numba
starts compiling one of them, which prints only on a cold cache: when no compiled kernel of
the current ``kernels.py`` is cached at all.  A command whose workers compile in their own
processes (seed groups, studies, sweeps) calls ``announce()`` before it starts them.
"""

from __future__ import annotations

import hashlib
import os
import sys
from collections.abc import Callable
from pathlib import Path

KERNELS = Path(__file__).with_name("kernels.py")

NOTICE = ("first run: compiling the simulation kernels into numba's cache, about 10 s, once "
          "(later runs load them in a fraction of a second)")

_announcer: Callable[[str], None] | None = None
_announced = False


def announce_with(say: Callable[[str], None] | None) -> None:
    """Print ``NOTICE`` with ``say`` before the kernels compile in this process (None: not)."""
    global _announcer
    _announcer = say


def announce() -> None:
    """``NOTICE`` through the registered ``say``, once per process, when ``is_cold()``.

    ``kernels`` calls it as numba starts compiling one of them; a command whose workers
    compile in their own processes calls it before it starts them."""
    global _announced
    if _announcer is not None and not _announced:
        _announced = True
        if is_cold():
            _announcer(NOTICE)


def tell(text: str) -> None:
    """``text`` through the registered ``say`` (none registered: nothing), for the other
    compiled loops' own first-run notice (``sim.mujoco_kernels``)."""
    if _announcer is not None:
        _announcer(text)


def cache_dir() -> Path:
    """The folder numba caches ``kernels`` in: ``NUMBA_CACHE_DIR/<package>_<hash>`` when set,
    else the ``__pycache__`` beside it if writable, else the user's cache folder (numba's
    own order of cache locators)."""
    package = KERNELS.parent.resolve()
    subpath = f"{package.name}_{hashlib.sha1(str(package).encode()).hexdigest()}"
    root = os.environ.get("NUMBA_CACHE_DIR")
    if root:
        return Path(root) / subpath
    in_tree = package / "__pycache__"
    if os.access(in_tree if in_tree.exists() else package, os.W_OK):
        return in_tree
    if sys.platform == "darwin":
        user = Path.home() / "Library" / "Caches"
    elif sys.platform == "win32":
        user = Path(os.environ.get("LOCALAPPDATA", Path.home()))
    else:
        user = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    return user / "numba" / subpath


def is_cold(source: Path = KERNELS) -> bool:
    """Whether no cached kernel matches the current ``kernels.py`` (or another kernel module
    of ``sim/``, ``source``): no index file (``kernels.*.nbi``) in ``cache_dir()`` holds the
    source's hash, numba's own freshness stamp.  False when numba's JIT is switched off
    (nothing compiles)."""
    if os.environ.get("NUMBA_DISABLE_JIT", "0") not in ("", "0"):
        return False
    stamp = hashlib.sha256(source.read_bytes()).digest()
    try:
        indexes = list(cache_dir().glob(f"{source.stem}.*.nbi"))
    except OSError:
        return True
    for index in indexes:
        try:
            if stamp in index.read_bytes():
                return False
        except OSError:
            continue
    return True
