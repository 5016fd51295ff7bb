"""Everything read back from a run folder is untrusted input: checked before use.

``read_npz`` reads each member's header first and refuses a wrong dtype or shape before
allocating anything (a crafted header cannot make us allocate gigabytes); ``check_agent``
checks the values a kernel indexes with (guide in [0, n_actions), transitions' states and
actions in range, visits >= 0, finite Q).  ``check_run_info`` and ``check_episodes`` check
``run.json`` and ``episodes.csv``.  Every failure is one ``CheckpointError`` line naming the
file, the field and what was expected.
"""

from __future__ import annotations

import json
import math
import zipfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from forcerl_cli.errors import CheckpointError
from forcerl_cli.sim.layouts import TRANSITIONS

# member -> (dtype kinds allowed, ndim or None for any)
Spec = Mapping[str, tuple[str, int | None]]


def read_npz(path: Path, spec: Spec, shapes: Mapping[str, tuple[int, ...]],
             what: str = "Q-table") -> dict[str, Any]:
    """The members of an ``.npz`` named in ``spec``, headers checked before any data is read.

    ``shapes`` pins exact shapes (a ``-1`` entry: any length on that axis).  Members not in
    ``spec`` are ignored; a member of the wrong kind, rank or shape is refused.  ``what``
    names the file in the messages.
    """
    path = Path(path)
    out: dict[str, Any] = {}
    try:
        zf = zipfile.ZipFile(path)
    except FileNotFoundError:
        raise CheckpointError(f"{path}: no {what} in this run folder") from None
    except (zipfile.BadZipFile, OSError, ValueError, EOFError) as exc:
        raise CheckpointError(f"{path}: corrupt or truncated {what} file ({exc})") from None
    with zf:
        names = {n.removesuffix(".npy"): n for n in zf.namelist()}
        for key, (kinds, ndim) in spec.items():
            if key not in names:
                continue
            try:
                with zf.open(names[key]) as f:
                    version = np.lib.format.read_magic(f)
                    shape, fortran, dtype = _read_header(f, version)
                    _check_header(path, key, dtype, shape, kinds, ndim, shapes.get(key))
                    out[key] = _read_body(f, shape, fortran, dtype)
            except CheckpointError:
                raise
            except (ValueError, OSError, EOFError, zipfile.BadZipFile, KeyError,
                    RuntimeError, NotImplementedError, OverflowError, TypeError) as exc:
                raise CheckpointError(f"{path}: member {key!r} is corrupt ({exc})") from None
    return out


def _read_header(f: Any, version: tuple[int, int]) -> tuple[tuple[int, ...], bool, np.dtype]:
    if version == (1, 0):
        return np.lib.format.read_array_header_1_0(f)
    if version == (2, 0):
        return np.lib.format.read_array_header_2_0(f)
    raise ValueError(f"unsupported .npy version {version}")


def _read_body(f: Any, shape: tuple[int, ...], fortran: bool, dtype: np.dtype) -> np.ndarray:
    count = math.prod(shape)
    arr = np.empty(count, dtype=dtype)  # the header's size, already checked against config
    flat = arr.view(np.uint8)
    got, step = 0, 1 << 20  # chunked: one huge zip read concatenates quadratically
    while got < len(flat):
        data = f.read(min(step, len(flat) - got))
        if not data:
            raise ValueError(f"truncated: {got} of {len(flat)} bytes")
        flat[got:got + len(data)] = np.frombuffer(data, np.uint8)
        got += len(data)
    return arr.reshape(shape[::-1]).T if fortran else arr.reshape(shape)


def _check_header(path: Path, key: str, dtype: np.dtype, shape: tuple[int, ...], kinds: str,
                  ndim: int | None, want: tuple[int, ...] | None) -> None:
    if dtype.hasobject or dtype.kind not in kinds or dtype.fields is not None:
        raise CheckpointError(f"{path}: {key} has dtype {dtype}, expected "
                              f"{_kind_words(kinds)}")
    if ndim is not None and len(shape) != ndim:
        raise CheckpointError(f"{path}: {key} has shape {shape}, expected {ndim} dimensions")
    if want is not None and (len(want) != len(shape) or any(
            w not in (-1, s) for w, s in zip(want, shape, strict=True))):
        raise CheckpointError(f"{path}: {key} has shape {shape}; the run's config needs "
                              f"{tuple('any' if w == -1 else w for w in want)}")
    if dtype.kind == "U" and dtype.itemsize > 4 * 1_000_000:
        raise CheckpointError(f"{path}: {key} is an implausibly long string")


def _kind_words(kinds: str) -> str:
    words = {"f": "floats", "i": "integers", "u": "unsigned integers", "U": "a string",
             "b": "booleans"}
    return " or ".join(words.get(k, k) for k in kinds)


def scalar_int(path: Path, data: Mapping[str, Any], key: str, lo: int = 0) -> int:
    v = data[key]
    if v.ndim != 0 or v.dtype.kind not in "iu" or int(v) < lo:
        raise CheckpointError(f"{path}: {key} = {v!r}: expected an integer >= {lo}")
    return int(v)


def scalar_float(path: Path, data: Mapping[str, Any], key: str, default: float = 0.0) -> float:
    if key not in data:
        return default
    v = data[key]
    if v.ndim != 0 or not math.isfinite(float(v)):
        raise CheckpointError(f"{path}: {key} = {v!r}: expected a finite number")
    return float(v)


def check_agent(path: Path, Q: np.ndarray, visits: np.ndarray, guide: np.ndarray,
                transitions: np.ndarray, n_states: int, n_actions: int) -> None:
    """The values kernels index with or divide by, checked (see the module docstring)."""
    if not np.isfinite(Q).all():
        raise CheckpointError(f"{path}: Q holds {int((~np.isfinite(Q)).sum())} non-finite "
                              "values (NaN or infinity)")
    if visits.size and visits.min() < 0:
        raise CheckpointError(f"{path}: visits holds negative counts (min {visits.min()})")
    if guide.size and (guide.min() < 0 or guide.max() >= n_actions):
        raise CheckpointError(f"{path}: guide holds actions outside [0, {n_actions}) "
                              f"(min {guide.min()}, max {guide.max()})")
    if len(transitions):
        t = transitions
        if not np.isfinite(t).all():
            raise CheckpointError(f"{path}: transitions hold non-finite values")
        c = TRANSITIONS.rows(t)
        s, a, s2, done = c["s"], c["a"], c["s2"], c["done"]
        if not all((v == np.round(v)).all() for v in (s, a, s2, done)):
            raise CheckpointError(f"{path}: transitions hold non-integer states or actions")
        if s.min() < 0 or s.max() >= n_states or s2.min() < 0 or s2.max() >= n_states:
            raise CheckpointError(f"{path}: transitions hold states outside [0, {n_states})")
        if a.min() < 0 or a.max() >= n_actions:
            raise CheckpointError(f"{path}: transitions hold actions outside [0, {n_actions})")
        if not np.isin(done, (0.0, 1.0)).all():
            raise CheckpointError(f"{path}: transitions' done flags must be 0 or 1")


_RUN_FIELDS: dict[str, tuple[type, ...]] = {
    "episodes_done": (int,), "seed": (int,), "status": (str,), "experiment": (str,),
    "train_seconds": (int, float), "substeps": (int,), "fingerprint": (str,),
    "created": (str,), "updated": (str,), "forcerl_version": (str,),
}


def check_run_info(path: Path, info: Any) -> dict[str, Any]:
    """``run.json``: a mapping whose known fields have the right types and signs."""
    if not isinstance(info, dict):
        raise CheckpointError(f"{path}: expected a JSON object, got {type(info).__name__}")
    for key, types in _RUN_FIELDS.items():
        if key not in info:
            continue
        v = info[key]
        if isinstance(v, bool) or not isinstance(v, types):
            names = " or ".join(t.__name__ for t in types)
            raise CheckpointError(f"{path}: {key} = {v!r}: expected {names}")
        if isinstance(v, int | float) and (not math.isfinite(v) or v < 0):
            raise CheckpointError(f"{path}: {key} = {v!r}: expected a finite number >= 0")
    return info


def parse_json(path: Path, text: str) -> Any:
    """JSON without NaN/Infinity constants (``json`` accepts them by default)."""
    def no_constant(name: str) -> Any:
        raise ValueError(f"{name} is not valid JSON")

    try:
        return json.loads(text, parse_constant=no_constant)
    except (ValueError, RecursionError) as exc:
        raise CheckpointError(f"{path}: corrupt JSON ({str(exc).splitlines()[0][:200]})"
                              ) from None


def check_episodes(path: Path, header: str, data: np.ndarray, columns: tuple[str, ...]
                   ) -> None:
    """``episodes.csv``: the expected header, finite numbers, episodes numbered 1, 2, ..."""
    if header.strip() != ",".join(columns):
        raise CheckpointError(f"{path}: header {header.strip()[:80]!r} is not "
                              f"{','.join(columns)!r}")
    if data.shape[1:] != (len(columns),):
        raise CheckpointError(f"{path}: rows must have {len(columns)} columns")
    if not np.isfinite(data).all():
        raise CheckpointError(f"{path}: holds non-finite values")
    episode = data[:, columns.index("episode")] if len(data) else data
    if len(data) and not (episode == np.arange(1, len(data) + 1)).all():
        bad = int(np.argmax(episode != np.arange(1, len(data) + 1)))
        raise CheckpointError(f"{path}: row {bad + 2} has episode {episode[bad]:g}, expected "
                              f"{bad + 1} (episodes are numbered 1, 2, ... without gaps)")
