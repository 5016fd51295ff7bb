"""``forcerl watch``: a run's greedy policy acting, streamed live to Rerun (rl-zoo's enjoy)."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import typer

from .common import TRUST_PICKLES, command_line, finite, user_errors
from .sinks import free_path

DEFAULT_STARTS = 3


@user_errors
def watch(
    run_dir: Path = typer.Argument(..., help="Run folder (forcerl train printed it), tabular "
                                   "or SB3.", metavar="RUN"),
    starts: int = typer.Option(None, "--starts", "--episodes", "-n", min=1,
                               help="Episodes from random evaluation starts, the first of "
                               f"forcerl evaluate's [default: {DEFAULT_STARTS}]."),
    seed: int = typer.Option(None, "--seed", help="Seed of those starts [default: "
                             "evaluation.seed, forcerl evaluate's]."),
    start: str = typer.Option(None, "--start", help="One given start Q1,Q2 [rad], e.g. 1,1 "
                              "(a spatial run: the tool's X,Y,Z [m])."),
    duration: float = typer.Option(None, "--duration", callback=finite,
                                   help="Horizon of each episode [s] (default: "
                                   "evaluation.duration, 6)."),
    speed: float = typer.Option(None, "--speed", min=0.0, callback=finite,
                                help="Playback speed for a live viewer, x real time; 0 = as "
                                "fast as possible [default: 1; a file is written at once]."),
    port: int = typer.Option(9876, "--port", min=1, max=65535,
                             help="Port of the running Rerun viewer."),
    rrd: Path = typer.Option(None, "--rrd", help="Record to this file instead of streaming "
                             "to a viewer (without a viewer, the stream goes to RUN/watch.rrd "
                             "and says so).", metavar="FILE.rrd"),
    spawn: bool = typer.Option(False, "--spawn", help="Start a Rerun viewer and stream to it."),
    trace: Path = typer.Option(None, "--trace", help="A spatial run: also write the episodes "
                               "as a spatial trace, which forcerl replay shows again.",
                               metavar="FILE.mcap"),
    trust_pickles: bool = TRUST_PICKLES,
) -> None:
    """Stream the greedy policy's episodes (arm, wall, forces, tool path) live to Rerun; a
    spatial run's in 3-D (arm, plate, opening, force arrows, curves)."""
    from forcerl_cli.errors import EvaluationError
    from forcerl_cli.viz import rerun_log as viz

    if viz.rerun_disabled():
        raise EvaluationError("RERUN=off in the environment disables Rerun: nothing to watch "
                              "(unset RERUN)")
    if start is not None and (starts is not None or seed is not None):
        raise EvaluationError("--start is one given start: give it without --starts and --seed")
    from forcerl_cli.learners.spatial_table import is_spatial_run

    if is_spatial_run(_run_folder(run_dir)):
        _watch_spatial(run_dir, starts, seed, start, duration, speed, port, rrd, spawn,
                       trace, trust_pickles)
        return
    if trace is not None:
        raise EvaluationError("--trace writes the episodes of a spatial run; a planar run's "
                              "are traced by forcerl evaluate RUN --trace")
    from forcerl_cli.viz import watch as w

    greedy = w.load_greedy(_run_folder(run_dir), trust_pickles)
    q = _starts(greedy.cfg, start, starts, seed)
    plan = viz.plan_sinks(live=rrd is None and not spawn, save=rrd, spawn=spawn,
                          fallback=free_path(run_dir, "watch", ".rrd"), port=port)
    if speed is not None and speed > 0 and rrd is not None and not spawn:
        viz.say(f"--speed {speed:g} paces a live viewer; {rrd} is written at once")
    greedy = greedy.with_model()  # before the recording: a bad model leaves no empty file
    rec = viz.open_planned("eval", plan)
    show = w.RerunEpisodes(rec, greedy.cfg, (1.0 if speed is None else speed) if plan.live
                           else 0.0)
    successes = 0

    def each(sr: Any, record: Any) -> None:
        nonlocal successes
        show(sr, record)
        successes += sr.outcome == "success"
        typer.echo(f"episode {sr.index + 1}/{len(q)}: start ({sr.q0[0]:.3f}, {sr.q0[1]:.3f}) "
                   f"rad: {w.outcome_line(sr)}")

    t0 = time.perf_counter()
    try:
        w.play(greedy, q, duration, each)
    except KeyboardInterrupt:
        typer.echo(f"error: interrupted after {show.shown} of {len(q)} episodes", err=True)
        raise typer.Exit(code=130) from None
    finally:
        rec.flush()
        rec.disconnect()
    target = getattr(rec, "recording_target", None)
    sinks = (["a live viewer"] if plan.live else []) + ([str(target)] if target else [])
    typer.echo(f"watched {_count(len(q), 'greedy episode')} of {run_dir} ({greedy.learner}): "
               f"{_count(successes, 'success')} -> {' and '.join(sinks)} "
               f"({time.perf_counter() - t0:.1f} s)")


def _watch_spatial(run_dir: Path, n: int | None, seed: int | None, start: str | None,
                   duration: float | None, speed: float | None, port: int, rrd: Path | None,
                   spawn: bool, trace: Path | None, trust_pickles: bool) -> None:
    """``forcerl watch`` of a spatial run: its greedy episodes in the 3-D views
    (``viz.watch_spatial``), and with ``trace`` a spatial trace of them."""
    from forcerl_cli.errors import StorageError
    from forcerl_cli.evaluation.spatial import spatial_draw, test_steps
    from forcerl_cli.io.spatial_trace import SpatialTraceWriter
    from forcerl_cli.sim.spatial import SpatialArm
    from forcerl_cli.viz import rerun_log as viz
    from forcerl_cli.viz import rerun_spatial as rs
    from forcerl_cli.viz import watch_spatial as ws

    greedy = ws.load_spatial_greedy(run_dir, trust_pickles)
    cfg = greedy.cfg
    test_steps(cfg, duration)  # a bad horizon before anything is built
    if start is not None:
        points = _spatial_start(start)
    else:
        points = ws.starts_of(cfg, DEFAULT_STARTS if n is None else n, seed)
    draw = spatial_draw(cfg)
    arm = SpatialArm(cfg, n_copies=1, draw=draw)
    arm.reset(0, points[0])  # a start the arm cannot reach: one line, before any file
    if trace is not None and (trace.is_dir() or not trace.parent.is_dir()):
        raise StorageError(f"{trace}: cannot write the trace there: "
                           + ("it is a folder; give a file.mcap" if trace.is_dir()
                              else f"no folder {trace.parent}"))
    plan = viz.plan_sinks(live=rrd is None and not spawn, save=rrd, spawn=spawn,
                          fallback=free_path(run_dir, "watch", ".rrd"), port=port)
    if speed is not None and speed > 0 and rrd is not None and not spawn:
        viz.say(f"--speed {speed:g} paces a live viewer; {rrd} is written at once")
    writer = (SpatialTraceWriter(trace, cfg, arm.model.nq, arm.model.nv, draw=draw,
                                 source="watch", command=command_line(),
                                 robot=arm.info.robot.sha256)
              if trace is not None else None)
    rec = viz.open_planned("spatial", plan, layout=rs.layout(cfg))
    views = rs.EpisodeViews(rec, cfg, arm.model, arm.info,
                            (1.0 if speed is None else speed) if plan.live else 0.0,
                            say=viz.say)
    successes = 0

    def each(w: Any) -> None:
        nonlocal successes
        views.show(w.episode, ws.outcome_line(w))
        if writer is not None:
            writer.add(w.episode)
        successes += w.outcome == "success"
        x, y, z = w.start
        typer.echo(f"episode {w.index + 1}/{len(points)}: start ({x:.3f}, {y:.3f}, {z:.3f}) "
                   f"m: {ws.outcome_line(w)}")

    t0 = time.perf_counter()
    try:
        ws.play(greedy, points, duration, seed, each, arm=arm)
    except KeyboardInterrupt:
        if writer is not None:  # the episodes shown so far
            writer.close()
        typer.echo(f"error: interrupted after {views.shown} of {len(points)} episodes",
                   err=True)
        raise typer.Exit(code=130) from None
    except BaseException:
        if writer is not None:
            writer.abort()
        raise
    finally:
        rec.flush()
        rec.disconnect()
    if writer is not None:
        writer.close()
    target = getattr(rec, "recording_target", None)
    sinks = (["a live viewer"] if plan.live else []) + ([str(target)] if target else [])
    sinks += [str(trace)] if trace is not None else []
    typer.echo(f"watched {_count(len(points), 'greedy episode')} of {run_dir} "
               f"({greedy.learner}): {_count(successes, 'success')} -> {' and '.join(sinks)} "
               f"({time.perf_counter() - t0:.1f} s)")


def _spatial_start(text: str) -> Any:
    """``'X,Y,Z'`` -> a (1, 3) start [m], refusing anything else in one line."""
    import math

    import numpy as np

    from forcerl_cli.errors import EvaluationError

    try:
        xyz = [float(v) for v in text.split(",")]
    except ValueError:
        xyz = []
    if len(xyz) != 3 or not all(math.isfinite(v) for v in xyz):
        raise EvaluationError(f"start {text!r}: a spatial run's start is the tool's X,Y,Z, "
                              "three finite numbers [m], e.g. 0.55,0,0.33", field="start")
    return np.array([xyz])


def _run_folder(path: Path) -> Path:
    """``path`` if it may be a run folder; a one-line error for what it is not."""
    from forcerl_cli.errors import CheckpointError
    from forcerl_cli.runs.groups import is_group

    if path.is_file():
        raise CheckpointError(f"{path}: a file, not a run folder (forcerl train prints the "
                              "run folder)")
    if path.is_dir() and is_group(path):
        raise CheckpointError(f"{path}: a seed group; watch one of its runs (the folders "
                              "inside it)")
    return path


def _starts(cfg: Any, start: str | None, n: int | None, seed: int | None) -> Any:
    """The starts, shape (n, 2) [rad]: the one given, or random evaluation starts."""
    import numpy as np

    from forcerl_cli.evaluation.protocol import check_start, evaluation_starts
    from forcerl_cli.experiments.evaluate_runs import checked_start

    if start is not None:
        q = checked_start(start)
        check_start(cfg, q)
        return np.array([q])
    return evaluation_starts(cfg, DEFAULT_STARTS if n is None else n, seed)


def _count(n: int, what: str) -> str:
    return f"{n} {what}" if n == 1 else f"{n} {what}{'es' if what.endswith('s') else 's'}"
