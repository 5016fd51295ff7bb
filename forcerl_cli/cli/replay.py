"""``forcerl replay``: any forcerl trace (train*.mcap, eval.mcap) into the Rerun views."""

from __future__ import annotations

import time
from pathlib import Path

import typer

from .common import user_errors


def _the_trace(path: Path) -> Path:
    """``path``, or the one trace in the folder ``path`` (a ``TraceError`` if it holds none
    or several)."""
    from forcerl_cli.errors import TraceError

    if not path.is_dir():
        return path
    found = sorted(path.glob("*.mcap"), key=lambda f: (len(f.name), f.name))
    if len(found) == 1:
        return found[0]
    if not found:
        raise TraceError(f"{path}: a folder without a trace (*.mcap); give a trace file")
    names = ", ".join(f.name for f in found)
    raise TraceError(f"{path}: a folder with {len(found)} traces ({names}); give one of them")


@user_errors
def replay(
    trace_file: Path = typer.Argument(..., help="A trace written by forcerl (train.mcap, "
                                      "train.2.mcap, eval.mcap), or a folder holding one "
                                      "(a run, an evaluation).", metavar="FILE.mcap"),
    rrd: Path = typer.Option(None, "--rrd", help="Write the recording here [default: "
                             "FILE.replay.rrd "
                             "beside the trace].", metavar="OUT.rrd"),
    live: bool = typer.Option(False, "--live", help="Stream to a running viewer instead."),
    spawn: bool = typer.Option(False, "--spawn", help="Start a viewer and stream to it."),
) -> None:
    """Rebuild the arm, learning curves, heatmaps and force plots of a trace in Rerun."""
    from forcerl_cli.io.mcap_reader import read_trace
    from forcerl_cli.viz import rerun_log as viz

    trace_file = _the_trace(trace_file)
    t0 = time.perf_counter()
    trace = read_trace(trace_file)
    t_read = time.perf_counter() - t0
    if viz.rerun_disabled():
        typer.echo(f"{trace_file}: valid {trace.kind} trace; RERUN=off, nothing recorded")
        return
    default = trace_file.with_suffix(".replay.rrd")
    out = rrd if rrd is not None or live or spawn else default
    rec = viz.open_recording(trace.kind, live=live, save=out, spawn=spawn,
                             fallback=default)
    counts = viz.replay(trace, rec)
    rec.flush()
    rec.disconnect()
    target = getattr(rec, "recording_target", None)
    where = f" -> {target}" if target else ""
    typer.echo(f"replayed {trace.kind} trace {trace_file}{where}: "
               + ", ".join(f"{v:,} {k}" for k, v in counts.items())
               + f" (read {t_read:.2f} s, total {time.perf_counter() - t0:.2f} s)")
