"""What forcerl writes as traces: the training sink (``McapSink``), the evaluation trace
(``write_eval_trace``), the exact 1 ms rebuild of a training episode, the selection of
traced episodes, and the trace file names of a run folder (``train.mcap``, ``train.2.mcap``
on resume, ``eval.mcap``).  The format: ``trace_schemas``."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import numpy as np

from forcerl_cli.io.mcap_writer import TraceWriter
from forcerl_cli.io.outputs import EpisodeSelection
from forcerl_cli.io.trace_schemas import TRACE_FORMAT, TRAIN_FILE, flatten
from forcerl_cli.sim import layouts as lay


def next_trace_path(run_dir: Path, name: str = TRAIN_FILE) -> Path:
    """``train.mcap`` if free, else ``train.2.mcap``, ``train.3.mcap``, ...; deletes the
    temporary files of sessions whose process is provably dead (never a live one's)."""
    from forcerl_cli.io.lock import sweep_stale_temporaries

    run_dir = Path(run_dir)
    stem = name.removesuffix(".mcap")
    sweep_stale_temporaries(run_dir)
    path, i = run_dir / name, 1
    while path.exists():
        i += 1
        path = run_dir / f"{stem}.{i}.mcap"
    return path


def trace_files(run_dir: Path, name: str = TRAIN_FILE) -> list[Path]:
    """The trace files of a run folder in session order."""
    stem = name.removesuffix(".mcap")
    found = [p for p in Path(run_dir).glob(f"{stem}*.mcap")
             if re.fullmatch(rf"{re.escape(stem)}(\.\d+)?\.mcap", p.name)]
    return sorted(found, key=lambda p: int(p.name.split(".")[1]) if p.name.count(".") == 2 else 1)


def rebuild_episode(cfg: Any, rows: np.ndarray) -> tuple[lay.Rows, np.ndarray]:
    """The exact 1 ms simulation of one training episode from its step-log rows.

    Physics is deterministic: ``CompiledArm.replay`` replays the episode's actions from the
    state at its first step (at rest, outside the recess).  Returns the ``layouts.RECORD``
    rows, one per substep (state at the substep's start; none past a blow-up), and the final
    state (``layouts.STATE``) after the last substep.
    """
    from forcerl_cli.sim.compiled import CompiledArm, start_state

    log = lay.STEP_LOG.rows(rows)
    st = start_state((log["q1"][0], log["q2"][0]), (log["dq1"][0], log["dq2"][0]))
    ro = CompiledArm(cfg).replay(st, log["action"].astype(np.int64))
    assert ro.record is not None
    return ro.record, ro.state


def sample_columns(rec: lay.Rows | np.ndarray, run: int | np.ndarray) -> dict[str, Any]:
    """Substep record rows (``layouts.RECORD``) -> ArmSample columns."""
    r = lay.RECORD.rows(np.asarray(rec))
    cols: dict[str, Any] = {name: r[name] for name in lay.RECORD.names}
    cols["action"] = r["action"].astype(np.int64).astype(np.uint32)
    cols["in_recess"] = r["in_recess"] != 0
    cols["hold"] = r["hold"].astype(np.uint32)
    cols["run"] = run
    return cols


def training_columns(cfg: Any, chunk: Any, agent: Any
                     ) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """A ``learning.TrainingChunk`` as /train/step and /train/episode columns.

    Both get ``sequence`` (global step, episode number) and ``log_time`` [ns]; the episode
    columns also ``sequence_step``, the global step of the episode's last step.
    """
    log = lay.STEP_LOG.rows(chunk.step_log)
    nsub = cfg.simulation.substeps_per_step
    step_ns = round(cfg.simulation.step_duration * 1e9)
    base = (agent.substeps - chunk.substeps) // nsub  # global steps before the chunk
    seq = np.arange(base, base + len(log), dtype=np.int64)
    ep0 = log["episode"].astype(np.int64)  # 0-based
    ep = chunk.episodes
    first_ep = int(ep["episode"][0]) - 1 if chunk.n else 0
    lr = cfg.learning
    state = log["state"].astype(np.int64)
    pos = state // (lr.velocity_bins ** 2) if lr.velocity_bins else state
    action = log["action"]
    m = (cfg.control.n_actions - 1) / 2
    steps = {
        "episode": ep0 + 1, "step": log["step"], "state": state,
        "q1_bin": pos // cfg.position_bins, "q2_bin": pos % cfg.position_bins,
        "action": action,
        "force_angle": (action - m) * np.pi / m,
        "reward": log["reward"], "epsilon": ep["epsilon"][ep0 - first_ep],
        "q_value": log["q_value"], "success": log["success"] != 0,
        "x": log["x"], "y": log["y"], "q1": log["q1"], "q2": log["q2"],
        "sequence": seq, "log_time": (seq + 1) * step_ns,
    }
    ends = base + np.cumsum(ep["steps"])
    episodes = dict(ep) | {"sequence": ep["episode"].astype(np.int64),
                           "log_time": ends * step_ns, "sequence_step": ends - 1}
    return steps, episodes


# -- the training sink ---------------------------------------------------------------------------
class McapSink:
    """``runner.Sink`` writing ``train.mcap`` (or ``train.N.mcap`` on resume) in the run folder."""

    def __init__(self, run_dir: Path, cfg: Any, first_episode: int, n_episodes: int,
                 trace_episodes: str | EpisodeSelection = "last", command: str = ""):
        from forcerl_cli import __version__

        self.cfg = cfg
        self.select = (trace_episodes if isinstance(trace_episodes, EpisodeSelection)
                       else EpisodeSelection.parse(trace_episodes))
        self.first, self.n = first_episode, n_episodes
        self.path = next_trace_path(run_dir)
        session = 1 if self.path.name == TRAIN_FILE else int(self.path.name.split(".")[1])
        sim = cfg.simulation
        self.nsub = sim.substeps_per_step
        self.step_ns = round(sim.step_duration * 1e9)
        self.dt_ns = round(sim.dt * 1e9)
        run_md = {"trace_format": TRACE_FORMAT, "kind": "train", "forcerl_version": __version__,
                  "experiment": cfg.name, "seed": str(cfg.seed),
                  "fingerprint": cfg.fingerprint(), "session": str(session),
                  "first_episode": str(first_episode + 1),
                  "planned_episodes": str(n_episodes), "command": command,
                  "trace_episodes": str(trace_episodes)}
        config_md = flatten(cfg.to_mapping()) | {"_yaml": cfg.to_yaml()}
        self.writer = TraceWriter(self.path, {"forcerl.run": run_md, "forcerl.config": config_md})
        self._last: tuple[np.ndarray, int] | None = None
        self._traced: set[int] = set()
        self.episodes_written = 0

    def chunk(self, cfg: Any, chunk: Any, agent: Any) -> None:
        steps, ep = training_columns(cfg, chunk, agent)
        self.writer.write_rows("/train/step", steps, steps["log_time"], steps["sequence"])
        self.writer.write_rows("/train/episode", ep, ep["log_time"], ep["sequence"])
        self.episodes_written += chunk.n
        log = chunk.step_log
        base = int(steps["sequence"][0]) if len(log) else 0
        ends = ep["sequence_step"] + 1
        starts = ends - ep["steps"]
        for i, e in enumerate(ep["episode"].tolist()):
            if self.select.wants(e):
                self._trace(log[starts[i] - base:ends[i] - base], e, int(starts[i]))
        if chunk.n:
            self._last = (log[starts[-1] - base:].copy(), int(starts[-1]))

    def _trace(self, rows: np.ndarray, episode: int, first_step: int) -> None:
        if episode in self._traced:
            return
        self._traced.add(episode)
        rec, _ = rebuild_episode(self.cfg, rows)
        k0 = first_step * self.nsub
        k = np.arange(k0, k0 + len(rec))
        self.writer.write_rows("/train/sim", sample_columns(rec, episode),
                               first_step * self.step_ns + (k - k0) * self.dt_ns, k)

    def close(self, status: str) -> None:
        if self.select.last and self._last is not None:
            rows, first_step = self._last
            self._trace(rows, int(lay.STEP_LOG.rows(rows)["episode"][0]) + 1, first_step)
        self.writer.add_metadata("forcerl.session", {
            "status": status, "episodes": str(self.episodes_written),
            **{f"messages{t.replace('/', '.')}": str(c) for t, c in self.writer.counts.items()}})
        self.writer.close()


# -- evaluation traces ---------------------------------------------------------------------------
EVENT_KINDS = (("first_contact_s", "first_contact"), ("recess_s", "recess_entered"),
               ("success_s", "success"), ("handover_s", "hand_over"))


class EvalTraceWriter:
    """``eval.mcap`` written start by start: ``add`` one start's ``/eval/run`` summary and,
    for a traced start, its 1 ms samples (``/eval/sim``) and events (``/eval/event``) as
    soon as it is simulated, so only one start's record is held in memory.  The file is
    written under a temporary name and renamed on ``close`` (``TraceWriter``); ``abort``
    drops it.  Call ``add`` in the order of the results (main policy first) and starts."""

    def __init__(self, path: Path, cfg: Any, command: str = ""):
        from forcerl_cli import __version__

        self.dt = cfg.simulation.dt
        self.dt_ns = round(self.dt * 1e9)
        run_md = {"trace_format": TRACE_FORMAT, "kind": "eval", "forcerl_version": __version__,
                  "experiment": cfg.name, "seed": str(cfg.seed),
                  "fingerprint": cfg.fingerprint(), "command": command}
        config_md = flatten(cfg.to_mapping()) | {"_yaml": cfg.to_yaml()}
        self.path = Path(path)
        self.writer = TraceWriter(self.path, {"forcerl.run": run_md, "forcerl.config": config_md})
        self.run, self.t0 = 0, 0
        self.traced = 0
        """traced starts written"""

    def add(self, label: str, sr: Any, tr: Any = None) -> None:
        """One start: ``sr`` an ``evaluation.StartResult``, ``tr`` its ``Trace`` or None."""
        w, t0 = self.writer, self.t0
        n = 0 if tr is None else len(tr.record)

        def opt(v: float | None) -> float:
            return -1.0 if v is None else float(v)

        w.write("/eval/run", {
            "run": self.run, "start": sr.index, "policy": label, "traced": tr is not None,
            "success": sr.outcome == "success", "category": sr.outcome,
            "first_contact": opt(sr.first_contact_s), "recess_entered": opt(sr.recess_s),
            "success_time": opt(sr.success_s), "peak_force": sr.peak_force_n,
            "final_force": sr.final_force_n, "q1_start": sr.q0[0],
            "q2_start": sr.q0[1]}, t0)
        this, self.run = self.run, self.run + 1
        if tr is None:
            return
        self.traced += 1
        rec = lay.RECORD.rows(np.asarray(tr.record))
        w.write_rows("/eval/sim", sample_columns(rec, this), t0 + np.arange(n) * self.dt_ns)
        force = np.hypot(rec["fx"], rec["fy"])
        for key, kind in EVENT_KINDS:
            t = tr.events.get(key)
            if t is None:
                continue
            i = min(n - 1, max(0, round(t / self.dt)))
            w.write("/eval/event", {"run": this, "t": t, "kind": kind,
                                    "value": float(force[i])}, t0 + round(t * 1e9))
        self.t0 += n * self.dt_ns

    def add_result(self, label: str, res: Any) -> None:
        """Every start of ``res`` (an ``evaluation.EvaluationResult``) with the traces it kept."""
        for sr in res.starts:
            self.add(label, sr, res.traces.get(sr.index))

    def close(self) -> Path:
        return self.writer.close()

    def abort(self) -> None:
        self.writer.abort()


def write_eval_trace(path: Path, cfg: Any, results: list[Any], labels: list[str] | None = None,
                     command: str = "") -> Path:
    """Write ``eval.mcap`` at once from results held in memory (``EvalTraceWriter``): per
    evaluation run an ``/eval/run`` summary; for each traced run its 1 ms samples
    (``/eval/sim``) and events (``/eval/event``).

    ``results`` are ``evaluation.EvaluationResult`` objects (main policy first).
    """
    w = EvalTraceWriter(path, cfg, command)
    try:
        for k, res in enumerate(results):
            w.add_result(labels[k] if labels else res.policy.name, res)
    except BaseException:
        w.abort()
        raise
    return w.close()
