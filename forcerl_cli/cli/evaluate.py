"""``forcerl evaluate``: the test simulation of a run, a seed group or a baseline policy."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import typer

from . import sinks as so
from .common import MEMORY_LIMIT, TRUST_PICKLES, command_line, emit_json, finite, user_errors


@user_errors
def evaluate(
    run_dir: Path = typer.Argument(None, help="Run folder or seed group (forcerl train --seeds).",
                                   metavar="RUN"),
    experiment: Path = typer.Option(None, "--experiment", "-e",
                                    help="Evaluate a baseline policy on this experiment, no run."),
    policy: str = typer.Option(None, "--policy", "-p", help="greedy (default for a run), random "
                               "or constant:ANGLE_DEG (default without a run: constant:0 = +x); "
                               "with --experiment also a Python policy MODULE:ATTR or "
                               "FILE.py:ATTR (a callable obs -> action, or SB3's predict). "
                               "A spatial experiment: greedy, random or constant:K (force "
                               "direction K; default without a run: constant:down)."),
    observation: str = typer.Option("discrete", "--observation", help="What a Python policy "
                                    "sees: discrete (state index) or continuous (float vector)."),
    starts: int = typer.Option(None, "--starts", help="Random starts from the evaluation seed "
                               "[default: evaluation.starts, 200]."),
    start: str = typer.Option(None, "--start", help="One given start Q1,Q2 [rad], e.g. 1,1."),
    duration: float = typer.Option(None, "--duration", callback=finite,
                                   help="Horizon [s] (default 6)."),
    lookup: str = typer.Option(None, "--lookup", help="step or substep guide-table lookup."),
    baselines: bool = typer.Option(False, "--baselines", help="Add random and always-+x rows."),
    hold_force: float = typer.Option(None, "--hold-force", callback=finite,
                                     help="At success, regulate the contact force to "
                                     "NEWTONS [N]."),
    name: str = typer.Option(None, "--name", help="Folder name under eval/."),
    out_dir: Path = typer.Option(None, "--out", help="With --experiment: write eval/ here."),
    json_out: bool = typer.Option(False, "--json", help="Print one JSON object on stdout."),
    engine: str = typer.Option(None, "--engine", help="Test on this physics engine, native or "
                               "mujoco (default: the run's own), e.g. a natively trained "
                               "table on MuJoCo (docs/engines.md)."),
    trace: str = so.EVAL_TRACE, rerun: bool = so.RERUN, rerun_save: Path = so.RERUN_SAVE,
    rerun_spawn: bool = so.RERUN_SPAWN, memory_limit: str = MEMORY_LIMIT,
    allow_mixed_budgets: bool = typer.Option(
        False, "--allow-mixed-budgets", help="Average a seed group whose seeds trained "
        "different numbers of episodes (e.g. after an interrupted group)."),
    trust_pickles: bool = TRUST_PICKLES,
) -> None:
    """Run the test simulation and report success with a 95 % interval."""
    from forcerl_cli.experiments import spatial_runs as sr

    if sr.is_spatial_target(run_dir) or sr.is_spatial_experiment(experiment):
        planar = {"--observation": observation != "discrete", "--start": start,
                  "--lookup": lookup, "--hold-force": hold_force, "--engine": engine,
                  "--trace": trace, "--rerun": rerun, "--rerun-save": rerun_save,
                  "--rerun-spawn": rerun_spawn}
        report: Any = sr.run_spatial_evaluation(sr.SpatialEvalRequest(
            run_dir=run_dir, experiment=experiment, policy=policy, n_starts=starts,
            duration=duration, baselines=baselines, name=name, out_dir=out_dir,
            allow_mixed_budgets=allow_mixed_budgets, trust_pickles=trust_pickles,
            refused=tuple(k for k, v in planar.items() if v not in (None, False))))
        outputs: list[str] = []
    else:
        from forcerl_cli.experiments.eval_request import EvalRequest, PolicySpec, checked_start
        from forcerl_cli.experiments.evaluate_runs import run_evaluation
        from forcerl_cli.io.outputs import OutputOptions

        out = OutputOptions(trace=False, eval_trace=so.parse_eval_trace(trace), rerun=rerun,
                            rerun_save=rerun_save, rerun_spawn=rerun_spawn)
        report = run_evaluation(EvalRequest(
            run_dir=run_dir, experiment=experiment,
            policy=PolicySpec.parse(policy) if policy else None, observation=observation,
            n_starts=starts, start=checked_start(start) if start else None,
            duration=duration, lookup=lookup, baselines=baselines, hold_force=hold_force,
            name=name, out_dir=out_dir, trace=out.eval_trace,
            allow_mixed_budgets=allow_mixed_budgets, trace_file=True, command=command_line(),
            engine=engine, trust_pickles=trust_pickles))
        outputs = so.evaluation_outputs(report, out)
    if json_out:
        emit_json(report.summary)
        return
    typer.echo(report.table())
    if report.folder is not None:
        typer.echo(f"written: {report.folder}")
    for line in outputs:
        typer.echo(line)
