"""Rerun views of training and evaluation: live sink, recordings and the replay of traces.

``rerun`` is imported inside the functions (``import rerun`` takes about 0.5 s), and
``RERUN=off`` in the environment turns every recording into a no-op (Rerun's own switch).

Entities (y is negated in the 2-D view, so the plane shows y up; timelines ``step`` = global
learning step or, in an evaluation, global substep, and ``sim_time`` = simulated seconds; per
episode data also carries ``episode``):

==========================  =====================================================
/world/wall                 both wall stages and the recess (static)
/world/arm/links, joints    the arm: base, elbow, tool, rebuilt from q1, q2
/world/eval/run_NNN/path    x-y path of evaluation run NNN
/train/curves/*             mean reward, filtered, filtered_heavy per episode
/train/epsilon, /success    epsilon; success rate over the last 100 episodes
/train/q/greedy, visits     guide-action map (SegmentationImage) and visit counts (Tensor)
/train/sim/*, /eval/*       1 ms signals: contact force, x(t), y(t)
/log                        text log (events, episode milestones)
==========================  =====================================================

All per-step and per-sample data goes in bulk with ``send_columns``, one call per entity
per training chunk or evaluation run, never ``log`` per sample.
"""

from __future__ import annotations

import colorsys
import os
import shutil
import socket
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from forcerl_cli.errors import StorageError

DEFAULT_PORT = 9876
APP_ID = "forcerl"


def rerun_disabled() -> bool:
    """``RERUN=off`` (or 0/false/no) disables Rerun, as the SDK itself does."""
    return os.environ.get("RERUN", "").strip().lower() in ("off", "0", "false", "no")


def viewer_listening(port: int = DEFAULT_PORT, host: str = "127.0.0.1",
                     timeout: float = 0.25) -> bool:
    """Is something accepting connections on ``host:port``?  (a few ms, never a stall)."""
    try:
        with socket.create_connection((host, port), timeout=timeout):
            return True
    except OSError:
        return False


def quiet_rerun_log() -> None:
    """Keep Rerun's own log (its WARN lines on stderr, such as the data a failed sink drops)
    to errors, unless the user set ``RUST_LOG``: a recording that fails is forcerl's one
    error line.  Called before rerun is first imported (it reads the variable then)."""
    os.environ.setdefault("RUST_LOG", "error")


def say(msg: str) -> None:
    print(f"rerun: {msg}", file=sys.stderr, flush=True)


@dataclass
class SinkPlan:
    """Where a recording goes, decided without importing rerun (see ``plan_sinks``)."""

    target: Path | None = None  # .rrd file, or None
    live: bool = False  # stream to the viewer on ``port`` (checked again when opening)
    spawn: bool = False  # start a viewer first
    fallback: Path | None = None  # the file to record to if the viewer is not there after all
    port: int = DEFAULT_PORT


def check_target(target: Path) -> None:
    """Make sure a recording can be written to ``target`` (its folder is created), before
    anything is recorded: otherwise one ``StorageError`` line."""
    target = Path(target)
    if target.is_dir():
        raise StorageError(f"{target}: cannot record: it is a folder; give a file.rrd")
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        with target.open("ab"):
            pass
    except OSError as exc:
        raise StorageError(f"{target}: cannot record: {exc.strerror}") from None


def plan_sinks(*, live: bool = False, save: Path | None = None, spawn: bool = False,
               fallback: Path | None = None, port: int = DEFAULT_PORT,
               say: Callable[[str], None] = say) -> SinkPlan:
    """The sinks asked for, with the cheap checks done at once (no ``import rerun``).

    ``live`` streams to a viewer on ``port`` if one listens; otherwise it says so at once
    and records to ``save`` or ``fallback``.  ``spawn`` starts a viewer first (only with a
    display; otherwise the same fallback).  ``save`` always records to that file.
    """
    target = save
    if save is not None:
        check_target(save)
    if spawn:
        if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
            say("no display to start the viewer on (DISPLAY is not set)")
            return SinkPlan(target=target or fallback, port=port)
        if shutil.which("rerun") is None:
            say("the rerun viewer executable is not on PATH")
            return SinkPlan(target=target or fallback, port=port)
        return SinkPlan(target=target, live=True, spawn=True, fallback=fallback, port=port)
    if live and not viewer_listening(port):
        target = target or fallback
        say(f"no viewer listening on 127.0.0.1:{port} (start one with `rerun`); "
            f"recording to {target} instead")
        live = False
    return SinkPlan(target=target, live=live, fallback=fallback, port=port)


def open_planned(kind: str, plan: SinkPlan, *, say: Callable[[str], None] = say,
                 recording_id: str | None = None, layout: Any = None) -> Any:
    """A ``RecordingStream`` with the forcerl blueprint (``layout``, else ``blueprint(kind)``)
    and the sinks of ``plan``."""
    quiet_rerun_log()
    import rerun as rr

    sinks: list[Any] = []
    target, port = plan.target, plan.port
    if plan.spawn:
        rr.spawn(port=port, connect=False)
        deadline = time.monotonic() + 5.0
        while not viewer_listening(port) and time.monotonic() < deadline:
            time.sleep(0.05)
    if plan.live:
        if viewer_listening(port):
            sinks.append(rr.GrpcSink(f"rerun+http://127.0.0.1:{port}/proxy"))
        else:
            target = target or plan.fallback
            say(f"no viewer listening on 127.0.0.1:{port} (start one with `rerun`); "
                f"recording to {target} instead")
    if target is not None:  # checked by plan_sinks (a fallback lies in the run folder)
        Path(target).parent.mkdir(parents=True, exist_ok=True)
        sinks.append(rr.FileSink(str(target)))
    rec = rr.RecordingStream(APP_ID, recording_id=recording_id)
    if sinks:
        try:
            rec.set_sinks(*sinks, default_blueprint=blueprint(kind) if layout is None
                          else layout)
        except RuntimeError as exc:  # Rerun's own: "Failed to create file: ..."
            raise StorageError(f"{target}: cannot record: {str(exc).split(',')[0]}") from None
    rec.recording_target = target  # type: ignore[attr-defined]
    return rec


def open_recording(kind: str, *, live: bool = False, save: Path | None = None,
                   spawn: bool = False, fallback: Path | None = None,
                   port: int = DEFAULT_PORT, say: Callable[[str], None] = say,
                   recording_id: str | None = None, layout: Any = None) -> Any:
    """``open_planned(kind, plan_sinks(...))``: the recording in this process."""
    plan = plan_sinks(live=live, save=save, spawn=spawn, fallback=fallback, port=port, say=say)
    return open_planned(kind, plan, say=say, recording_id=recording_id, layout=layout)


# -- blueprint ---------------------------------------------------------------------------------
def blueprint(kind: str) -> Any:
    """The Rerun views: arm and wall, learning curves, heatmaps; evaluation signals; the 3-D
    views of a spatial experiment (``kind`` spatial: ``rerun_spatial.blueprint``)."""
    import rerun as rr
    import rerun.blueprint as rrb

    if kind == "spatial":
        from forcerl_cli.viz.rerun_spatial import blueprint as spatial_blueprint

        return spatial_blueprint()
    whole = rrb.TimeAxis(view_range=rr.TimeRange(start=rrb.TimeRangeBoundary.infinite(),
                                                 end=rrb.TimeRangeBoundary.infinite()))
    arm = rrb.Vertical(
        rrb.Spatial2DView(origin="/world", name="Arm and wall (y up)",
                          visual_bounds=rrb.VisualBounds2D(x_range=[-0.75, 0.85],
                                                           y_range=[-0.75, 0.75])),
        rrb.TextLogView(origin="/log", name="Log"), row_shares=[3, 1])
    if kind == "eval":
        signals = rrb.Vertical(
            rrb.TimeSeriesView(origin="/eval/force", name="Contact force [N]"),
            rrb.TimeSeriesView(origin="/eval/x", name="x(t) [m]"),
            rrb.TimeSeriesView(origin="/eval/y", name="y(t) [m]"))
        layout = rrb.Horizontal(arm, signals, column_shares=[3, 2])
        timeline = "sim_time"
    else:
        curves = rrb.Vertical(
            rrb.TimeSeriesView(origin="/train/curves", name="Mean reward and filtered",
                               axis_x=whole),
            rrb.TimeSeriesView(origin="/train/epsilon", name="Epsilon", axis_x=whole,
                               axis_y=rrb.ScalarAxis(range=(0.0, 1.0))),
            rrb.TimeSeriesView(origin="/train/success", name="Success (last 100)",
                               axis_x=whole, axis_y=rrb.ScalarAxis(range=(0.0, 1.0))),
            rrb.TimeSeriesView(origin="/train/greedy", name="Greedy success (timeline: episode)",
                               axis_x=whole, axis_y=rrb.ScalarAxis(range=(0.0, 1.0))),
            rrb.TimeSeriesView(origin="/train/sim", name="Traced episodes: force, x, y"))
        maps = rrb.Vertical(
            rrb.Spatial2DView(origin="/train/q/greedy", name="Guide action (q1 bin down)"),
            rrb.TensorView(origin="/train/q/visits", name="Visit counts",
                           scalar_mapping=rrb.TensorScalarMapping(colormap="viridis")))
        layout = rrb.Horizontal(arm, curves, maps, column_shares=[2, 2, 1])
        timeline = "step"
    return rrb.Blueprint(layout, rrb.TimePanel(timeline=timeline),
                         rrb.SelectionPanel(state="collapsed"),
                         rrb.BlueprintPanel(state="collapsed"), collapse_panels=False)


# -- pieces --------------------------------------------------------------------------------------
def arm_points(cfg: Any, q1: np.ndarray, q2: np.ndarray) -> np.ndarray:
    """Base, elbow and tool for each (q1, q2): shape (n, 3, 2), y negated for display."""
    l1, l2 = cfg.arm.l1, cfg.arm.l2
    n = len(q1)
    pts = np.zeros((n, 3, 2))
    pts[:, 1, 0], pts[:, 1, 1] = l1 * np.cos(q1), l1 * np.sin(q1)
    pts[:, 2, 0] = pts[:, 1, 0] + l2 * np.cos(q1 + q2)
    pts[:, 2, 1] = pts[:, 1, 1] + l2 * np.sin(q1 + q2)
    pts[:, :, 1] *= -1.0
    return pts


def action_colors(n_actions: int) -> list[tuple[int, str, tuple[int, int, int]]]:
    """Annotation classes: one hue per force direction, 255 = never updated."""
    m = (n_actions - 1) / 2
    out = []
    for a in range(n_actions):
        deg = (a - m) * 180.0 / m
        r, g, b = colorsys.hsv_to_rgb(((a - m) / (2 * m)) % 1.0, 0.85, 0.95)
        out.append((a, f"{deg:+.0f} deg", (int(255 * r), int(255 * g), int(255 * b))))
    out.append((255, "not learned", (30, 30, 30)))
    return out


def log_static(rec: Any, cfg: Any, kind: str) -> None:
    """Wall, base and styles, once per recording."""
    import rerun as rr

    w = cfg.wall
    top = cfg.arm.reach
    strips = [
        [[w.x1, -top], [w.x1, -w.gap_half], [w.x2, -w.gap_half], [w.x2, w.gap_half],
         [w.x1, w.gap_half], [w.x1, top]],
    ]
    rec.log("/world/wall", rr.LineStrips2D(strips, radii=0.006, colors=[160, 160, 160]),
            static=True)
    rec.log("/world/base", rr.Points2D([[0.0, 0.0]], radii=0.02, colors=[255, 255, 255]),
            static=True)
    rec.log("/world/arm/links", rr.LineStrips2D.from_fields(radii=0.012,
                                                            colors=[220, 220, 220]), static=True)
    rec.log("/world/arm/joints", rr.Points2D.from_fields(radii=0.02, colors=[255, 200, 0]),
            static=True)
    if kind == "train":
        for name, color in (("mean_reward", [120, 120, 255]), ("filtered", [255, 140, 0]),
                            ("filtered_heavy", [220, 30, 30])):
            rec.log(f"/train/curves/{name}", rr.SeriesLines(colors=color, names=name),
                    static=True)
        rec.log("/train/q/greedy", rr.AnnotationContext(action_colors(cfg.control.n_actions)),
                static=True)


def _idx(rr: Any, step: np.ndarray, sim_time: np.ndarray,
         episode: np.ndarray | None = None) -> list[Any]:
    out = [rr.TimeColumn("step", sequence=step), rr.TimeColumn("sim_time", duration=sim_time)]
    if episode is not None:
        out.append(rr.TimeColumn("episode", sequence=episode))
    return out


def log_arm(rec: Any, cfg: Any, index: list[Any], q1: np.ndarray, q2: np.ndarray,
            entity: str = "/world/arm") -> None:
    import rerun as rr

    pts = arm_points(cfg, q1, q2)
    n = len(pts)
    rec.send_columns(f"{entity}/links", indexes=index,
                     columns=rr.LineStrips2D.columns(strips=pts).partition(np.ones(n, int)))
    rec.send_columns(f"{entity}/joints", indexes=index,
                     columns=rr.Points2D.columns(positions=pts.reshape(-1, 2)).partition(
                         np.full(n, 3)))


def log_training(rec: Any, cfg: Any, steps: dict[str, np.ndarray],
                 episodes: dict[str, np.ndarray], history: list[np.ndarray]) -> None:
    """One chunk of training: the arm at every step, the curves per episode.

    ``steps`` and ``episodes`` are /train/step and /train/episode columns (with
    ``sequence`` = global step, ``log_time`` in ns); ``history`` keeps recent successes.
    """
    import rerun as rr

    if len(steps["sequence"]):
        seq = steps["sequence"]
        log_arm(rec, cfg, _idx(rr, seq, steps["log_time"] * 1e-9), steps["q1"], steps["q2"])
    if not len(episodes["episode"]):
        return
    t = episodes["log_time"] * 1e-9
    step_col = np.round(t / cfg.simulation.step_duration).astype(np.int64) - 1
    index = _idx(rr, step_col, t, episodes["episode"].astype(np.int64))
    for name in ("mean_reward", "filtered", "filtered_heavy"):
        rec.send_columns(f"/train/curves/{name}", indexes=index,
                         columns=rr.Scalars.columns(scalars=episodes[name]))
    rec.send_columns("/train/epsilon", indexes=index,
                     columns=rr.Scalars.columns(scalars=episodes["epsilon"]))
    history.append(episodes["success"].astype(np.float64))
    succ = np.concatenate(history)
    if len(succ) > 100 + len(episodes["success"]):
        succ = succ[-(100 + len(episodes["success"])):]
        history[:] = [succ]
    csum = np.concatenate([[0.0], np.cumsum(succ)])
    ends = np.arange(len(succ) - len(episodes["success"]), len(succ)) + 1
    starts = np.maximum(0, ends - 100)
    rate = (csum[ends] - csum[starts]) / (ends - starts)
    rec.send_columns("/train/success", indexes=index, columns=rr.Scalars.columns(scalars=rate))


def table_maps(cfg: Any, guide: np.ndarray, visits: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray]:
    """Guide action (uint8) and visit counts (int32) over the position bins (q1, q2 bins,
    or tool x, y bins with ``learning.state: tool_position``)."""
    n = cfg.position_bins
    nv = cfg.learning.velocity_bins
    # with velocity bins, show the guide at the middle velocity bins (near rest)
    g = guide.reshape(n, n, -1)[:, :, (nv // 2) * nv + nv // 2] if nv else guide.reshape(n, n)
    v = visits.reshape(n, n, -1).sum(axis=2)
    return np.asarray(g, np.uint8), v.astype(np.int32)


def log_maps(rec: Any, step: int, sim_time: float, greedy: np.ndarray, visits: np.ndarray,
             episode: int) -> None:
    """The two maps of ``table_maps`` at one time."""
    import rerun as rr

    rec.set_time("step", sequence=int(step))
    rec.set_time("sim_time", duration=float(sim_time))
    rec.set_time("episode", sequence=int(episode))
    rec.log("/train/q/greedy", rr.SegmentationImage(greedy))
    rec.log("/train/q/visits", rr.Tensor(visits, dim_names=["q1_bin", "q2_bin"]))


def log_tables(rec: Any, cfg: Any, step: int, sim_time: float, guide: np.ndarray,
               visits: np.ndarray, episode: int) -> None:
    """Guide-action map and visit counts over (q1 bin, q2 bin), at one time."""
    log_maps(rec, step, sim_time, *table_maps(cfg, guide, visits), episode)


def log_samples(rec: Any, cfg: Any, cols: dict[str, np.ndarray], prefix: str,
                name: str, step: np.ndarray | None = None, arm_every: int = 10,
                path_entity: str | None = None) -> None:
    """1 ms ArmSample columns: force, x(t), y(t) and the arm (every ``arm_every`` samples)."""
    import rerun as rr

    t = cols["log_time"] * 1e-9
    seq = cols["sequence"] if step is None else step
    index = _idx(rr, seq, t)
    force = np.stack([cols["fx"], cols["fy"], np.hypot(cols["fx"], cols["fy"])], axis=1)
    rec.send_columns(f"{prefix}/force/{name}", indexes=index,
                     columns=rr.Scalars.columns(scalars=force))
    rec.send_columns(f"{prefix}/x/{name}", indexes=index,
                     columns=rr.Scalars.columns(scalars=cols["x"]))
    rec.send_columns(f"{prefix}/y/{name}", indexes=index,
                     columns=rr.Scalars.columns(scalars=cols["y"]))
    sel = slice(None, None, max(1, arm_every))
    log_arm(rec, cfg, _idx(rr, seq[sel], t[sel]), cols["q1"][sel], cols["q2"][sel])
    if path_entity is not None:
        path = np.stack([cols["x"], -cols["y"]], axis=1)
        rec.set_time("step", sequence=int(seq[-1]))
        rec.set_time("sim_time", duration=float(t[-1]))
        rec.log(path_entity, rr.LineStrips2D([path], radii=0.003, colors=[0, 200, 255]))


def log_evaluation(rec: Any, cfg: Any, trace_topics: dict[str, dict[str, np.ndarray]]) -> int:
    """The /eval/* topics of an evaluation trace; returns the samples logged."""
    import rerun as rr

    sim = trace_topics.get("/eval/sim")
    runs = trace_topics.get("/eval/run")
    events = trace_topics.get("/eval/event")
    n = 0
    if sim is not None and len(sim["run"]):
        order = np.argsort(sim["run"], kind="stable")
        ids, first = np.unique(sim["run"][order], return_index=True)
        bounds = list(first) + [len(order)]
        for j, r in enumerate(ids.tolist()):
            sel = order[bounds[j]:bounds[j + 1]]
            cols = {k: v[sel] for k, v in sim.items()}
            log_samples(rec, cfg, cols, "/eval", f"run_{r:03d}",
                        path_entity=f"/world/eval/run_{r:03d}/path")
            n += len(sel)
    if runs is not None:
        for i in range(len(runs["run"])):
            rec.set_time("sim_time", duration=runs["log_time"][i] * 1e-9)
            rec.log("/log", rr.TextLog(
                f"run {runs['run'][i]} (start {runs['start'][i]}, {runs['policy'][i]}): "
                f"{runs['category'][i]}, peak force {runs['peak_force'][i]:.1f} N"))
    if events is not None:
        for i in range(len(events["run"])):
            rec.set_time("sim_time", duration=events["log_time"][i] * 1e-9)
            rec.log("/log", rr.TextLog(f"run {events['run'][i]}: {events['kind'][i]} at "
                                       f"{events['t'][i]:.3f} s ({events['value'][i]:.1f} N)",
                                       level=rr.TextLogLevel.INFO))
    return n


def log_evaluation_point(rec: Any, row: dict[str, Any]) -> None:
    """One greedy evaluation during training (an ``evaluations.csv`` row) on the
    ``episode`` timeline: the success rate and its 95 % Wilson interval."""
    import rerun as rr

    index = [rr.TimeColumn("episode", sequence=[int(row["episode"])]),
             rr.TimeColumn("env_steps", sequence=[int(row["env_steps"])])]
    for name, key in (("success", "success_rate"), ("ci_low", "ci_low"),
                      ("ci_high", "ci_high")):
        rec.send_columns(f"/train/greedy/{name}", indexes=index,
                         columns=rr.Scalars.columns(scalars=[float(row[key])]))


# -- live sink ---------------------------------------------------------------------------------
def chunk_payload(cfg: Any, chunk: Any, agent: Any) -> dict[str, Any]:
    """What ``RerunSink`` logs of a ``learning.TrainingChunk``, as compact numpy arrays.

    Fresh copies (nothing shared with the training buffers), picklable, no rerun needed:
    the first global step, the joint angles of each step, the episode columns (with
    ``log_time`` [ns] and ``sequence_step`` as in ``trace_sinks.training_columns``) and the
    guide / visit maps after the chunk.  ``RerunSink.log_payload`` logs it.
    """
    from forcerl_cli.sim.layouts import STEP_LOG

    nsub = cfg.simulation.substeps_per_step
    step_ns = round(cfg.simulation.step_duration * 1e9)
    base = (agent.substeps - chunk.substeps) // nsub  # global steps before the chunk
    ep = chunk.episodes
    ends = base + np.cumsum(ep["steps"])
    episodes = {k: np.array(ep[k]) for k in ("episode", "mean_reward", "filtered",
                                             "filtered_heavy", "epsilon", "success")}
    episodes |= {"log_time": ends * step_ns, "sequence_step": ends - 1}
    maps = table_maps(cfg, agent.guide, agent.visits) if chunk.n else None
    log = STEP_LOG.rows(chunk.step_log)
    return {"base": int(base), "step_ns": step_ns, "q1": log["q1"].copy(),
            "q2": log["q2"].copy(), "episodes": episodes, "maps": maps}


class RerunSink:
    """``runner.Sink`` streaming each training chunk to Rerun in bulk.

    ``chunk`` = ``log_payload(chunk_payload(...))``; ``viz_process`` runs the same sink in a
    child process and sends it the payloads.
    """

    def __init__(self, cfg: Any, rec: Any):
        self.cfg, self.rec = cfg, rec
        self._history: list[np.ndarray] = []
        log_static(rec, cfg, "train")

    def chunk(self, cfg: Any, chunk: Any, agent: Any) -> None:
        self.log_payload(chunk_payload(cfg, chunk, agent))

    def log_payload(self, payload: dict[str, Any]) -> None:
        seq = payload["base"] + np.arange(len(payload["q1"]), dtype=np.int64)
        steps = {"sequence": seq, "log_time": (seq + 1) * payload["step_ns"],
                 "q1": payload["q1"], "q2": payload["q2"]}
        episodes = payload["episodes"]
        log_training(self.rec, self.cfg, steps, episodes, self._history)
        if len(episodes["episode"]) and payload["maps"] is not None:
            log_maps(self.rec, int(episodes["sequence_step"][-1]),
                     float(episodes["log_time"][-1]) * 1e-9, *payload["maps"],
                     int(episodes["episode"][-1]))

    def evaluation(self, cfg: Any, row: dict[str, Any]) -> None:
        log_evaluation_point(self.rec, row)

    def close(self, status: str) -> None:
        import rerun as rr

        self.rec.log("/log", rr.TextLog(f"training {status}"))
        self.rec.flush()
        self.rec.disconnect()


# -- replay -------------------------------------------------------------------------------------
def replay(trace: Any, rec: Any, snapshots: int = 50) -> dict[str, int]:
    """Log a ``mcap_reader.Trace`` (training or evaluation) into ``rec``; returns counts."""
    cfg = trace.config()
    kind = trace.kind
    log_static(rec, cfg, kind)
    counts: dict[str, int] = {}
    if kind == "eval":
        counts["samples"] = log_evaluation(rec, cfg, trace.topics)
        return counts
    steps = trace.topics.get("/train/step")
    episodes = trace.topics.get("/train/episode")
    from forcerl_cli.io.mcap_reader import empty_columns

    steps = steps if steps is not None else empty_columns("TrainStep")
    episodes = episodes if episodes is not None else empty_columns("TrainEpisode")
    log_training(rec, cfg, steps, episodes, [])
    counts["steps"], counts["episodes"] = len(steps["sequence"]), len(episodes["episode"])
    _replay_tables(rec, cfg, steps, snapshots)
    sim = trace.topics.get("/train/sim")
    counts["samples"] = 0
    if sim is not None and len(sim["run"]):
        nsub = cfg.simulation.substeps_per_step
        for ep in np.unique(sim["run"]).tolist():
            sel = sim["run"] == ep
            cols = {k: v[sel] for k, v in sim.items()}
            log_samples(rec, cfg, cols, "/train/sim", f"episode_{ep}",
                        step=cols["sequence"] // nsub)
            counts["samples"] += int(sel.sum())
    return counts


def _replay_tables(rec: Any, cfg: Any, steps: dict[str, np.ndarray], snapshots: int) -> None:
    """Guide map and visit counts rebuilt from the step log at ``snapshots`` times.

    Q(s, a) is the last logged value; the guide is its first argmax over the updated actions
    (255 where no action of the state was updated: its guide entry was still random).
    Visits count executed steps (a ``skip`` success step is counted too).
    """
    n = len(steps["sequence"])
    if n == 0:
        return
    n_s, n_a = cfg.n_states, cfg.control.n_actions
    Q = np.full((n_s, n_a), -np.inf)
    visits = np.zeros((n_s, n_a), np.int64)
    cuts = np.unique(np.linspace(0, n, min(snapshots, n) + 1).astype(int))[1:]
    lo = 0
    for hi in cuts:
        s, a = steps["state"][lo:hi].astype(np.int64), steps["action"][lo:hi].astype(np.int64)
        Q[s, a] = steps["q_value"][lo:hi]
        np.add.at(visits, (s, a), 1)
        learned = np.isfinite(Q).any(axis=1)
        guide = np.where(learned, np.argmax(np.where(np.isfinite(Q), Q, -np.inf), axis=1), 255)
        log_tables(rec, cfg, int(steps["sequence"][hi - 1]),
                   float(steps["log_time"][hi - 1]) * 1e-9, guide, visits,
                   int(steps["episode"][hi - 1]))
        lo = hi
