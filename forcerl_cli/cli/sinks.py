"""Trace and Rerun options shared by ``train``, ``resume`` and ``evaluate``, and the sinks
they build (``trace_sinks.McapSink``, ``viz.RerunSink``)."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import typer

from forcerl_cli.io.outputs import OutputOptions

from .common import command_line


def _check_trace_episodes(value: str | None) -> str | None:
    from forcerl_cli.errors import TraceError
    from forcerl_cli.io.outputs import EpisodeSelection

    try:
        EpisodeSelection.parse(value)
    except TraceError as exc:
        raise typer.BadParameter(str(exc).split(": ", 1)[-1]) from None
    return value


def _finite(value: float | None) -> float | None:
    from .common import finite

    return finite(value)


CHECKPOINT_SECONDS = typer.Option(
    10.0, "--checkpoint-seconds", min=0.0, callback=_finite,
    help="Save the checkpoint (qtable.npz or sb3_checkpoint.npz), episodes.csv and run.json "
    "at least this often while training (and always at the end and on Ctrl-C); 0 = after "
    "every chunk of episodes.")
TRACE = typer.Option(True, "--trace/--no-trace",
                     help="Write train.mcap (one message per step and per episode).")
TRACE_EPISODES = typer.Option(
    "none", "--trace-episodes", callback=_check_trace_episodes,
    help="Episodes whose full 1 ms simulation goes into the trace: numbers from 1, ranges "
    "a-b, last, every:K, all or none, e.g. 1,500,last (the first use compiles the rollout "
    "kernel, a few seconds once).")
RERUN = typer.Option(False, "--rerun", help="Stream to a running Rerun viewer (127.0.0.1:9876)"
                     "; without one, say so and record to an .rrd in the run folder.")
RERUN_SAVE = typer.Option(None, "--rerun-save", help="Record the Rerun views to FILE.rrd.",
                          metavar="FILE.rrd")
RERUN_SPAWN = typer.Option(False, "--rerun-spawn", help="Start a Rerun viewer and stream to it.")


EVAL_EVERY = typer.Option(
    None, "--eval-every", min=-1, help="Greedy evaluation every N episodes into "
    "evaluations.csv (the override evaluation.eval_every=N; 0 = auto: 10 per run, fewer for "
    "the table; -1 = off).")
EVAL_STARTS = typer.Option(
    None, "--eval-starts", min=1, help="Starts of that evaluation: the first K evaluation "
    "starts (evaluation.eval_starts, default 20).")


def with_eval_overrides(args: list[str] | None, seed: int | None, eval_every: int | None,
                        eval_starts: int | None) -> list[str]:
    """``args`` plus the overrides that --seed, --eval-every and --eval-starts stand for."""
    from .common import split_experiment_args

    path, overrides = split_experiment_args(args)
    extra = [f"{k}={v}" for k, v in (("seed", seed), ("evaluation.eval_every", eval_every),
                                     ("evaluation.eval_starts", eval_starts)) if v is not None]
    return ([path] if path is not None else []) + overrides + extra


def free_path(folder: Path, stem: str, suffix: str) -> Path:
    """``folder/stem.suffix``, or ``stem.2.suffix``, ... if taken."""
    path, i = Path(folder) / f"{stem}{suffix}", 1
    while path.exists():
        i += 1
        path = Path(folder) / f"{stem}.{i}{suffix}"
    return path


def open_rerun(kind: str, folder: Path, out: OutputOptions) -> Any:
    """A Rerun recording stream, or None when no Rerun option is given or ``RERUN=off``."""
    if not out.wants_rerun:
        return None
    from forcerl_cli.viz import rerun_log as viz

    if viz.rerun_disabled():
        typer.echo("rerun: RERUN=off in the environment, no Rerun recording", err=True)
        return None
    return viz.open_recording(kind, live=out.rerun, save=out.rerun_save, spawn=out.rerun_spawn,
                              fallback=free_path(folder, kind, ".rrd"))


@contextlib.contextmanager
def rerun_process(out: OutputOptions) -> Iterator[Any]:
    """A ``viz_process.RerunProcess`` started now (the child imports rerun while this process
    goes on), or None when no Rerun option is given or ``RERUN=off``.  Closed on the way out
    if the training loop did not close it."""
    if not out.wants_rerun:
        yield None
        return
    from forcerl_cli.viz import rerun_log as viz

    if viz.rerun_disabled():
        typer.echo("rerun: RERUN=off in the environment, no Rerun recording", err=True)
        yield None
        return
    if out.rerun_save is not None:  # a file that cannot be written: refused before the run
        viz.check_target(out.rerun_save)
    from forcerl_cli.viz.rerun_process import RerunProcess

    with RerunProcess.start() as proc:
        yield proc


def recording_kept(rerun_proc: Any, run_dir: Path) -> None:
    """After the run's summary: a ``StorageError`` (exit 2) naming what the Rerun recording
    lost, if it failed mid-run; the run itself is saved either way."""
    lost = getattr(rerun_proc, "lost", None)
    if lost is not None:
        from forcerl_cli.errors import StorageError

        raise StorageError(f"{lost}; the run is saved, and forcerl replay {run_dir} rebuilds "
                           "the views from its trace")


def warn_untraced_episodes(out: OutputOptions, first: int, n: int, tabular: bool) -> None:
    """One warning line on stderr when ``--trace-episodes`` asks for an episode that this
    session (episodes ``first + 1 .. first + n``) will not trace."""
    spec = out.trace_episodes
    sel = out.episodes
    if not (sel.numbers or sel.ranges or sel.every or sel.last or sel.all):
        return
    if not out.trace:
        why = "--no-trace writes no train.mcap; nothing traced"
    elif not tabular:
        why = "an SB3 run writes no train.mcap; nothing traced"
    elif missed := sel.unreached(first, n):
        why = (f"this session trains episodes {first + 1}-{first + n}; nothing traced for "
               + ", ".join(missed))
    else:
        return
    typer.echo(f"warning: --trace-episodes {spec}: {why}", err=True)


def training_sinks(cfg: Any, run_dir: Path, agent: Any, n: int, out: OutputOptions,
                   rerun_proc: Any = None) -> list[Any]:
    """The sinks ``runs.training.train_run`` feeds, from the command's output options.

    With ``rerun_proc`` (from ``rerun_process``) the Rerun views are recorded in that child
    process; without it, any Rerun option records in this process (``viz.RerunSink``).
    """

    warn_untraced_episodes(out, agent.episodes_done if agent is not None else 0, n,
                           tabular=agent is not None)
    sinks: list[Any] = []
    if out.trace and agent is not None:  # an SB3 learner: no step trace
        from forcerl_cli.io.trace_sinks import McapSink

        sinks.append(McapSink(run_dir, cfg, agent.episodes_done, n, out.trace_episodes,
                              command=command_line()))
    if rerun_proc is not None:
        from forcerl_cli.viz import rerun_log as viz

        rerun_proc.open("train", cfg, viz.plan_sinks(
            live=out.rerun, save=out.rerun_save, spawn=out.rerun_spawn,
            fallback=free_path(run_dir, "train", ".rrd")))
        sinks.append(rerun_proc)
        return sinks
    rec = open_rerun("train", run_dir, out)
    if rec is not None:
        from forcerl_cli.viz.rerun_log import RerunSink

        sinks.append(RerunSink(cfg, rec))
    return sinks


EVAL_TRACE = typer.Option(None, "--trace", help="Starts whose 1 ms simulation goes into "
                          "eval.mcap: indices from 0 (e.g. 0,1,2) or all [default: none; a "
                          "single --start is always traced].", metavar="STARTS")


def parse_eval_trace(text: str | None) -> tuple[int, ...] | str:
    """``--trace`` of evaluate: 'all', 'none' or comma-separated start indices."""
    from forcerl_cli.errors import TraceError

    if text is None or text.strip().lower() in ("", "none"):
        return ()
    if text.strip().lower() == "all":
        return "all"
    try:
        out = tuple(int(v) for v in text.split(","))
    except ValueError:
        raise TraceError(f"--trace {text!r}: expected start indices such as 0,1,2 or 'all'"
                         ) from None
    if any(v < 0 for v in out):
        raise TraceError(f"--trace {text!r}: start indices count from 0")
    return out


def evaluation_outputs(report: Any, out: OutputOptions) -> list[str]:
    """Write ``eval.mcap`` beside the evaluation's summary (or in the current folder), unless
    the evaluation streamed it already (``report.trace_path``), and feed the Rerun views
    from it; returns lines to print."""
    from forcerl_cli.io.mcap_reader import read_trace
    from forcerl_cli.io.trace_schemas import EVAL_FILE
    from forcerl_cli.io.trace_sinks import write_eval_trace
    from forcerl_cli.viz import rerun_log as viz

    folder = report.folder if report.folder is not None else Path(".")
    path = report.trace_path
    if path is None and report.folder is None and not any(r.traces for r in report.results):
        if out.wants_rerun:
            typer.echo("rerun: nothing to show (no traced start); add --trace", err=True)
        return []
    if path is None:
        path = write_eval_trace(Path(folder) / EVAL_FILE, report.config,
                                report.results, report.labels, command_line())
    lines = [f"trace: {path}"]
    rec = open_rerun("eval", Path(folder), out)
    if rec is not None:
        viz.replay(read_trace(path), rec)
        rec.flush()
        rec.disconnect()
        target = getattr(rec, "recording_target", None)
        if target:
            lines.append(f"rerun recording: {target}")
    return lines
