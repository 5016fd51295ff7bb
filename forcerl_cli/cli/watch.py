"""``forcerl watch``: a run's greedy policy acting, streamed live to Rerun (rl-zoo's enjoy)."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import typer

from .common import TRUST_PICKLES, finite, user_errors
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
    start: str = typer.Option(None, "--start", help="One given start Q1,Q2 [rad], e.g. 1,1."),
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
    trust_pickles: bool = TRUST_PICKLES,
) -> None:
    """Stream the greedy policy's episodes (arm, wall, forces, tool path) live to Rerun."""
    from forcerl_cli.errors import EvaluationError
    from forcerl_cli.viz import rerun_log as viz

    if viz.rerun_disabled():
        raise EvaluationError("RERUN=off in the environment disables Rerun: nothing to watch "
                              "(unset RERUN)")
    if start is not None and (starts is not None or seed is not None):
        raise EvaluationError("--start is one given start: give it without --starts and --seed")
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
