"""``forcerl resume`` (alias ``addrun``, the thesis's name): add episodes to a run."""

from __future__ import annotations

from pathlib import Path

import typer

from . import sinks as so
from .common import MEMORY_LIMIT, TRUST_PICKLES, command_line, user_errors
from .train import refuse_spatial_outputs, report, train_with_hooks


@user_errors
def resume(
    run_dir: Path = typer.Argument(..., help="Run folder written by forcerl train.",
                                   metavar="RUN"),
    episodes: int = typer.Option(None, "--episodes", "-n", min=1,
                                 help="Episodes to add (default: episodes.count)."),
    json_out: bool = typer.Option(False, "--json", help="Print the summary as one JSON object."),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress output."),
    checkpoint_seconds: float = so.CHECKPOINT_SECONDS,
    trace: bool = so.TRACE, trace_episodes: str = so.TRACE_EPISODES, rerun: bool = so.RERUN,
    rerun_save: Path = so.RERUN_SAVE, rerun_spawn: bool = so.RERUN_SPAWN,
    eval_every: int = so.EVAL_EVERY, eval_starts: int = so.EVAL_STARTS,
    memory_limit: str = MEMORY_LIMIT, trust_pickles: bool = TRUST_PICKLES,
) -> None:
    """Continue a run in place: Q-table, RNG, epsilon schedule and curves carry on."""
    from forcerl_cli.io.outputs import OutputOptions

    out = OutputOptions(trace=trace, trace_episodes=trace_episodes, rerun=rerun,
                        rerun_save=rerun_save, rerun_spawn=rerun_spawn)
    # first of all: a child process starts importing rerun on the second core
    with so.rerun_process(out) as rerun_proc:
        from forcerl_cli.io import resources
        from forcerl_cli.runs.folder import RunFolder
        from forcerl_cli.runs.signals import stop_on_sigint

        # signals from here on stop the run cleanly, even while it loads and compiles
        with stop_on_sigint(), RunFolder.open(run_dir, command=command_line(),
                                              trust_pickles=trust_pickles) as run:
            refuse_spatial_outputs(run.cfg, out)
            n = episodes or run.cfg.episodes.count
            done = run.learner.episodes_done
            resources.check(resources.training_estimate(run.cfg, done + n),
                            f"resuming {run_dir}")
            summary = train_with_hooks(run, n, out, rerun_proc, "resuming",
                                       quiet=quiet or json_out,
                                       checkpoint_seconds=checkpoint_seconds,
                                       eval_every=eval_every, eval_starts=eval_starts)
    report(summary, json_out)
    so.recording_kept(rerun_proc, summary["run_dir"])
