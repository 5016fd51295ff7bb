"""``forcerl train``: train a new run from an experiment file."""

from __future__ import annotations

import contextlib
from pathlib import Path
from typing import Any

import typer

from forcerl_cli.errors import ForcerlError

from . import sinks as so
from .common import (
    EXPERIMENT_HELP,
    MEMORY_LIMIT,
    command_line,
    emit_json,
    load_from_args,
    user_errors,
)


@user_errors
def train(
    args: list[str] = typer.Argument(None, help=EXPERIMENT_HELP, show_default=False,
                                    metavar="EXPERIMENT"),
    episodes: int = typer.Option(None, "--episodes", "-n", min=1,
                                 help="Episodes to train (default: episodes.count)."),
    runs_dir: Path = typer.Option(Path("runs"), "--runs-dir", help="Where run folders go."),
    json_out: bool = typer.Option(False, "--json", help="Print the summary as one JSON object."),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress output."),
    checkpoint_seconds: float = so.CHECKPOINT_SECONDS,
    seeds: str = typer.Option(None, "--seeds", help="One run per seed (e.g. 0-9) on all cores, "
                              "in a seed group; forcerl evaluate GROUP reports the spread."),
    trace: bool = so.TRACE, trace_episodes: str = so.TRACE_EPISODES, rerun: bool = so.RERUN,
    rerun_save: Path = so.RERUN_SAVE, rerun_spawn: bool = so.RERUN_SPAWN,
    seed: int = typer.Option(None, "--seed", min=0, help="Training seed: the same as the "
                             "override seed=N (rl-zoo3's spelling)."),
    eval_every: int = so.EVAL_EVERY, eval_starts: int = so.EVAL_STARTS,
    memory_limit: str = MEMORY_LIMIT,
) -> None:
    """Train (tabular Q-learning or an SB3 agent) into a run folder under runs/<experiment>/."""
    from forcerl_cli.io.outputs import OutputOptions

    args = so.with_eval_overrides(args, seed, eval_every, eval_starts)

    out = OutputOptions(trace=trace, trace_episodes=trace_episodes, rerun=rerun,
                        rerun_save=rerun_save, rerun_spawn=rerun_spawn)
    if seeds is not None:
        from .train_group import train_group_command

        if out.wants_rerun:
            raise ForcerlError("--rerun/--rerun-save/--rerun-spawn record a single run; with "
                               "--seeds every run writes its train.mcap, which forcerl replay "
                               "turns into Rerun views")
        return train_group_command(args, seeds, episodes, runs_dir, json_out, quiet, out)
    from forcerl_cli.runs.signals import stop_on_sigint

    # first of all: a child process starts importing rerun on the second core; signals from
    # here on stop the run cleanly, even while it is created and compiled
    with so.rerun_process(out) as rerun_proc, stop_on_sigint():
        from forcerl_cli.io import resources
        from forcerl_cli.learners.select import learner_for
        from forcerl_cli.runs.folder import RunFolder

        cfg = load_from_args(args)
        refuse_spatial_outputs(cfg, out)
        n = episodes or cfg.episodes.count
        resources.check(resources.training_estimate(cfg, n), f"training {cfg.name}")
        learner = learner_for(cfg)
        with RunFolder.create(cfg, runs_dir, command=command_line(),
                              learner=learner) as run:
            if not quiet and not json_out:
                typer.echo(f"training {cfg.name} (seed {cfg.seed}) for {n} episodes into "
                           f"{run.path}", err=True)
            summary = train_with_hooks(run, n, out, rerun_proc, "training",
                                       quiet=quiet or json_out,
                                       checkpoint_seconds=checkpoint_seconds)
    report(summary, json_out)
    so.recording_kept(rerun_proc, summary["run_dir"])


def refuse_spatial_outputs(cfg: Any, out: Any) -> None:
    """What a spatial run cannot record while it trains: a trace of its steps, Rerun (as
    an SB3 run, it writes no train.mcap)."""
    from forcerl_cli.config import is_spatial

    if not is_spatial(cfg):
        return
    traced = out.trace and out.trace_episodes != "none"
    asked = [flag for flag, on in (("--trace-episodes", traced), ("--rerun", out.rerun),
                                   ("--rerun-save", out.rerun_save is not None),
                                   ("--rerun-spawn", out.rerun_spawn)) if on]
    if asked:
        raise ForcerlError(f"{', '.join(asked)}: a spatial experiment's training records no "
                           "step trace and no Rerun views yet; train without, then watch the "
                           "policy with forcerl watch RUN (--trace FILE.mcap keeps its "
                           "episodes)")


class ProgressHook:
    """The progress bar as a training hook: it counts the episodes of each chunk (no more
    than the session's budget: SB3's parallel envs may end a few past it)."""

    def __init__(self, bar: Any):
        self.bar = bar

    def chunk(self, cfg: Any, chunk: Any) -> None:
        n = min(chunk.n, self.bar.total - self.bar.done)
        if n > 0:
            with contextlib.suppress(OSError):  # a closed terminal (SIGHUP)
                self.bar.advance(n)

    def close(self, status: str) -> None:
        pass


def train_with_hooks(run: Any, n: int, out: Any, rerun_proc: Any, label: str, *,
                     quiet: bool, **options: Any) -> dict[str, Any]:
    """``train_run`` with the command's sinks and its progress bar; the summary as JSON."""
    from forcerl_cli.runs.training import StepSink, train_run
    from forcerl_cli.viz.progress import Progress

    learner = run.learner  # the table's step log feeds the trace and Rerun sinks
    sinks = so.training_sinks(run.cfg, run.path, getattr(learner, "state", None), n, out,
                              rerun_proc)
    with Progress(n, label, quiet=quiet) as bar:
        hooks = [*map(StepSink, sinks), ProgressHook(bar)]
        return train_run(run, learner, n, hooks, **options).to_json()


def report(summary: dict, json_out: bool) -> None:
    """The end-of-run summary: JSON on stdout, or a few readable lines."""
    from forcerl_cli.runs.folder import RunStatus

    if json_out:
        emit_json(summary)
        return
    s = summary
    rate = s["training_success_last_100"]
    typer.echo(
        f"{s['status']}: {s['episodes_done']} episodes ({s.get('env_steps', 0):,} env steps) "
        f"in {s['train_seconds']:.2f} s "
        f"({s['substeps']:,} substeps, {s['ns_per_substep']} ns each); success in the last "
        f"100 training episodes (exploring): {'-' if rate is None else f'{rate:.0%}'}"
        f"\nrun: {s['run_dir']}"
    )
    if s.get("greedy_success") is not None:
        lo, hi = s["greedy_success_ci95"]
        typer.echo(f"greedy policy: {s['greedy_success']:.0%} success on "
                   f"{s['greedy_n_starts']} evaluation starts (95 % interval {lo:.0%}-{hi:.0%})")
    if s["status"] == RunStatus.INTERRUPTED:
        typer.echo(f"checkpoint saved; continue with: forcerl resume {s['run_dir']}")
    else:  # training success counts exploring episodes; the greedy policy is measured apart
        typer.echo(f"measure the learned policy with: forcerl evaluate {s['run_dir']}")
