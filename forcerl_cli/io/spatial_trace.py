"""Spatial traces: episodes of the 3-D tasks as MCAP (``/spatial/sim``, ``/spatial/run``).

An episode is recorded step by step (``EpisodeRecorder``: the state at its start, then one
row per learning step), written with its summary (``SpatialTraceWriter``, ``write``), and
read back checked (``read_episodes``).  The rows are ``trace_schemas.SPATIAL_SAMPLE``
columns; ``qpos``/``qvel`` are the scene model's whole state vectors, so that a replay
recomputes every body's pose from them with the scene's model (``viz.rerun_spatial``).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from forcerl_cli.errors import TraceError
from forcerl_cli.io.mcap_writer import TraceWriter
from forcerl_cli.io.trace_schemas import (
    SPATIAL_KIND,
    SPATIAL_MAX_NQ,
    SPATIAL_SAMPLE,
    TRACE_FORMAT,
    flatten,
)

SPATIAL_FILE = "spatial.mcap"
"""the default name of a spatial trace"""

_SCALARS = tuple(n for n in SPATIAL_SAMPLE.names
                 if not n.startswith(("qpos_", "qvel_")))
"""the sample columns besides ``qpos_*`` and ``qvel_*``"""
_PLATE = ("plate_x", "plate_y", "plate_z", "plate_qw", "plate_qx", "plate_qy", "plate_qz")


@dataclass
class SpatialEpisode:
    """One traced episode: ``qpos`` (n, nq), ``qvel`` (n, nv) and the other sample columns
    (``columns[name]``, length n), with its summary."""

    qpos: np.ndarray
    qvel: np.ndarray
    columns: dict[str, np.ndarray]
    start: np.ndarray
    """the tool's start, world (3,) [m]"""
    plate: np.ndarray
    """the plate's pose: its top-face centre (3,) [m] and orientation (4,), w first"""
    policy: str = "greedy"
    index: int = 0
    """the start's index in its evaluation"""

    def __len__(self) -> int:
        return len(self.qpos)

    @property
    def success(self) -> bool:
        return bool(len(self) and self.columns["success"][-1])

    @property
    def success_time(self) -> float | None:
        hit = np.flatnonzero(self.columns["success"])
        return float(self.columns["t"][hit[0]]) if len(hit) else None


@dataclass
class EpisodeRecorder:
    """Collects an episode row by row: ``add`` the state at the start (``step`` 0, no
    reward), then after each learning step."""

    start: np.ndarray
    plate: np.ndarray
    """the plate's pose, as ``SpatialEpisode.plate``"""
    policy: str = "greedy"
    index: int = 0
    _rows: list[dict[str, Any]] = field(default_factory=list)
    _qpos: list[np.ndarray] = field(default_factory=list)
    _qvel: list[np.ndarray] = field(default_factory=list)

    def add(self, *, t: float, qpos: np.ndarray, qvel: np.ndarray, tool: np.ndarray,
            command: np.ndarray, contact: np.ndarray, floor_force: float, latch: bool,
            success: bool, reward: float = 0.0, status: int = 0) -> None:
        self._qpos.append(np.array(qpos, dtype=np.float64))
        self._qvel.append(np.array(qvel, dtype=np.float64))
        tool, command, contact = (np.asarray(v, dtype=np.float64).reshape(3)
                                  for v in (tool, command, contact))
        self._rows.append({
            "step": len(self._rows), "t": float(t),
            "tool_x": tool[0], "tool_y": tool[1], "tool_z": tool[2],
            "cmd_x": command[0], "cmd_y": command[1], "cmd_z": command[2],
            "contact_x": contact[0], "contact_y": contact[1], "contact_z": contact[2],
            "floor_force": float(floor_force), "latch": bool(latch), "success": bool(success),
            "reward": float(reward), "status": int(status)})

    def episode(self) -> SpatialEpisode:
        kinds = dict((f.name, f.kind) for f in SPATIAL_SAMPLE.fields)
        cols = {k: np.array([r[k] for r in self._rows],
                            dtype=bool if kinds[k] == "bool" else
                            np.int64 if kinds[k] == "i64" else np.float64)
                for k in _SCALARS}
        nq = len(self._qpos[0]) if self._qpos else 0
        nv = len(self._qvel[0]) if self._qvel else 0
        return SpatialEpisode(np.array(self._qpos).reshape(-1, nq),
                              np.array(self._qvel).reshape(-1, nv), cols,
                              np.asarray(self.start, dtype=np.float64).reshape(3),
                              np.asarray(self.plate, dtype=np.float64).reshape(7),
                              self.policy, self.index)


def _padded(a: np.ndarray, prefix: str) -> dict[str, np.ndarray]:
    out = {}
    for i in range(SPATIAL_MAX_NQ):
        out[f"{prefix}_{i}"] = a[:, i] if i < a.shape[1] else np.zeros(len(a))
    return out


class SpatialTraceWriter:
    """A spatial trace written episode by episode (``add``), under a temporary name until
    ``close`` (``TraceWriter``).  ``nq``/``nv`` are the scene model's; a model with more than
    ``SPATIAL_MAX_NQ`` of either is refused at once.  ``draw`` is the perturbation draw the
    scene was built with (None: none), ``source`` what made the episodes, ``robot`` the
    SHA-256 of the robot's model file (a replay says when it has changed)."""

    def __init__(self, path: Path, cfg: Any, nq: int, nv: int, *, draw: Mapping[str, float]
                 | None = None, source: str = "evaluation", command: str = "",
                 robot: str = ""):
        from forcerl_cli import __version__

        if max(nq, nv) > SPATIAL_MAX_NQ:
            raise TraceError(f"{path}: the scene's model has nq = {nq}, nv = {nv}; a spatial "
                             f"trace holds at most {SPATIAL_MAX_NQ} of each")
        self.nq, self.nv = nq, nv
        self.step = float(cfg.simulation.step_duration)
        run_md = {"trace_format": TRACE_FORMAT, "kind": SPATIAL_KIND,
                  "forcerl_version": __version__, "experiment": str(cfg.name),
                  "seed": str(cfg.seed), "fingerprint": cfg.fingerprint(),
                  "command": command, "source": source, "nq": str(nq), "nv": str(nv),
                  "robot_sha256": robot}
        config_md = flatten(cfg.to_mapping()) | {"_yaml": cfg.to_yaml()}
        draw_md = {str(k): repr(float(v)) for k, v in dict(draw or {}).items()}
        self.path = Path(path)
        self.writer = TraceWriter(self.path, {"forcerl.run": run_md,
                                              "forcerl.config": config_md,
                                              "forcerl.draw": draw_md})
        self.run, self.t0 = 0, 0

    def add(self, ep: SpatialEpisode) -> None:
        """One episode: its ``/spatial/run`` summary and its samples, laid after the last."""
        n = len(ep)
        if ep.qpos.shape != (n, self.nq) or ep.qvel.shape != (n, self.nv):
            raise ValueError(f"episode state of shape {ep.qpos.shape}, {ep.qvel.shape}; the "
                             f"trace holds (n, {self.nq}), (n, {self.nv})")
        w, t0 = self.writer, self.t0
        floor = ep.columns["floor_force"]
        w.write("/spatial/run", {
            "run": self.run, "start": ep.index, "policy": ep.policy, "success": ep.success,
            "steps": max(0, n - 1),
            "success_time": -1.0 if ep.success_time is None else ep.success_time,
            "start_x": ep.start[0], "start_y": ep.start[1], "start_z": ep.start[2],
            "peak_floor_force": float(floor.max()) if n else 0.0}
            | dict(zip(_PLATE, ep.plate.tolist(), strict=True)), t0)
        if n:
            cols = dict(ep.columns) | _padded(ep.qpos, "qpos") | _padded(ep.qvel, "qvel")
            cols["run"] = np.full(n, self.run, np.uint32)
            log = t0 + np.round(np.asarray(ep.columns["t"]) * 1e9).astype(np.int64)
            w.write_rows("/spatial/sim", cols, log)
            self.t0 = int(log[-1]) + round(self.step * 1e9)
        self.run += 1

    def close(self) -> Path:
        return self.writer.close()

    def abort(self) -> None:
        self.writer.abort()


def write(path: Path, cfg: Any, episodes: Iterable[SpatialEpisode], nq: int, nv: int,
          **kwargs: Any) -> Path:
    """A spatial trace of ``episodes`` at once (``SpatialTraceWriter``'s arguments)."""
    w = SpatialTraceWriter(path, cfg, nq, nv, **kwargs)
    try:
        for ep in episodes:
            w.add(ep)
    except BaseException:
        w.abort()
        raise
    return w.close()


# -- reading -------------------------------------------------------------------------------------
def is_spatial_trace(trace: Any) -> bool:
    return trace.kind == SPATIAL_KIND


def draw_of(trace: Any) -> dict[str, float] | None:
    """The perturbation draw a spatial trace's scene was built with (None: none)."""
    md = trace.metadata.get("forcerl.draw") or {}
    out = {}
    for k, v in md.items():
        try:
            out[k] = float(v)
        except ValueError:
            raise TraceError(f"{trace.path}: draw value {k} = {v!r} is not a number") from None
        if not math.isfinite(out[k]):
            raise TraceError(f"{trace.path}: draw value {k} = {v!r} is not finite")
    return out or None


def _size(trace: Any, key: str) -> int:
    v = trace.metadata.get("forcerl.run", {}).get(key, "")
    if not v.isdigit() or not 0 <= int(v) <= SPATIAL_MAX_NQ:
        raise TraceError(f"{trace.path}: {key} = {v!r}: a spatial trace says its model's {key}, "
                         f"0 to {SPATIAL_MAX_NQ}")
    return int(v)


def read_episodes(trace: Any) -> list[SpatialEpisode]:
    """A spatial trace's episodes (a ``mcap_reader.Trace``), checked: ``nq``/``nv`` in range,
    the run numbers those of ``/spatial/run``, every value finite."""
    nq, nv = _size(trace, "nq"), _size(trace, "nv")
    sim = trace.topics.get("/spatial/sim")
    runs = trace.topics.get("/spatial/run")
    if runs is None:
        raise TraceError(f"{trace.path}: a spatial trace without /spatial/run")
    out = []
    for i in range(len(runs["run"])):
        r = int(runs["run"][i])
        sel = np.flatnonzero(sim["run"] == r) if sim is not None else np.zeros(0, np.int64)
        cols = {k: sim[k][sel] for k in _SCALARS} if sim is not None else {}
        if sim is not None:
            qpos = np.stack([sim[f"qpos_{j}"][sel] for j in range(nq)], 1).reshape(-1, nq)
            qvel = np.stack([sim[f"qvel_{j}"][sel] for j in range(nv)], 1).reshape(-1, nv)
            floats = [qpos, qvel] + [np.asarray(cols[k], np.float64) for k in _SCALARS]
            if not all(np.isfinite(a).all() for a in floats):
                raise TraceError(f"{trace.path}: episode {r} holds a value that is not finite")
        else:
            qpos, qvel = np.zeros((0, nq)), np.zeros((0, nv))
        start = np.array([runs["start_x"][i], runs["start_y"][i], runs["start_z"][i]])
        plate = np.array([runs[k][i] for k in _PLATE], dtype=np.float64)
        if not (np.isfinite(start).all() and np.isfinite(plate).all()
                and abs(np.linalg.norm(plate[3:]) - 1.0) < 1e-6):
            raise TraceError(f"{trace.path}: episode {r}: its start or plate pose is not a "
                             "finite position and unit quaternion")
        out.append(SpatialEpisode(qpos, qvel, cols, start, plate, str(runs["policy"][i]),
                                  int(runs["start"][i])))
    if sim is not None and len(sim["run"]) and not np.isin(sim["run"], runs["run"]).all():
        raise TraceError(f"{trace.path}: samples of an episode that /spatial/run does not list")
    return out
