"""``forcerl replay``: any forcerl trace (train*.mcap, eval.mcap, a spatial trace) into the
Rerun views (a spatial trace into the 3-D views of ``viz.rerun_spatial``)."""

from __future__ import annotations

import re
import time
from pathlib import Path

import typer

from .common import plain_path, user_errors

_SESSION = re.compile(r"train(\.\d+)?\.mcap")


def _the_traces(path: Path) -> list[Path]:
    """``[path]``, or the traces of the folder ``path``: its one trace, or every session's
    training trace of a resumed run (train.mcap, train.2.mcap, ...).  A ``TraceError`` if it
    holds none, or several that are not one run's sessions."""
    from forcerl_cli.errors import TraceError

    if not path.is_dir():
        return [path]
    found = sorted(path.glob("*.mcap"), key=lambda f: (len(f.name), f.name))
    if len(found) == 1 or (found and all(_SESSION.fullmatch(f.name) for f in found)):
        return found
    if not found:
        raise TraceError(f"{path}: a folder without a trace (*.mcap); give a trace file")
    names = ", ".join(f.name for f in found)
    raise TraceError(f"{path}: a folder with {len(found)} traces ({names}); give one of them")


@user_errors
def replay(
    trace_file: Path = typer.Argument(..., help="A trace written by forcerl (train.mcap, "
                                      "train.2.mcap, eval.mcap, a spatial run's watch "
                                      "--trace), or a folder holding one (a run, an "
                                      "evaluation).", metavar="FILE.mcap"),
    rrd: Path = typer.Option(None, "--rrd", callback=plain_path,
                             help="Write the recording here [default: "
                             "FILE.replay.rrd "
                             "beside the trace].", metavar="OUT.rrd"),
    live: bool = typer.Option(False, "--live", help="Stream to a running viewer instead."),
    spawn: bool = typer.Option(False, "--spawn", help="Start a viewer and stream to it."),
) -> None:
    """Rebuild the arm, learning curves, heatmaps and force plots of a trace in Rerun."""
    from forcerl_cli.io.mcap_reader import join_sessions, read_trace
    from forcerl_cli.viz import rerun_log as viz

    files = _the_traces(trace_file)
    t0 = time.perf_counter()
    trace = join_sessions([read_trace(f) for f in files], warn=viz.say)
    trace_file = files[0]
    if trace.kind == "spatial":  # its episodes checked before "valid" is said
        from forcerl_cli.io.spatial_trace import read_episodes

        read_episodes(trace)
    t_read = time.perf_counter() - t0
    if viz.rerun_disabled():
        typer.echo(f"{trace_file}: valid {trace.kind} trace; RERUN=off, nothing recorded")
        return
    default = trace_file.with_suffix(".replay.rrd")
    out = rrd if rrd is not None or live or spawn else default
    if trace.kind == "spatial":  # a 3-D task: the arm's poses from its qpos
        from forcerl_cli.viz import rerun_spatial

        rec = viz.open_recording(trace.kind, live=live, save=out, spawn=spawn,
                                 fallback=default,
                                 layout=rerun_spatial.layout(rerun_spatial.trace_config(trace)))
        counts = rerun_spatial.replay(trace, rec, say=viz.say)
    else:
        rec = viz.open_recording(trace.kind, live=live, save=out, spawn=spawn,
                                 fallback=default)
        counts = viz.replay(trace, rec)
    rec.flush()
    rec.disconnect()
    target = getattr(rec, "recording_target", None)
    where = f" -> {target}" if target else ""
    what = (f"{trace.kind} trace {trace_file}" if len(files) == 1 else
            f"{len(files)} training sessions ({', '.join(f.name for f in files)})")
    typer.echo(f"replayed {what}{where}: "
               + ", ".join(f"{v:,} {k}" for k, v in counts.items())
               + f" (read {t_read:.2f} s, total {time.perf_counter() - t0:.2f} s)")
