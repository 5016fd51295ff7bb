"""``forcerl study``: compare experiments and ablations over training seeds."""

from __future__ import annotations

from pathlib import Path

import typer

from forcerl_cli.sim import kernel_cache

from .common import (
    MEMORY_LIMIT,
    PRESETS,
    command_line,
    emit_json,
    refuse_spatial,
    user_errors,
)


@user_errors
def study(
    entries: list[str] = typer.Argument(..., help="Experiment files (or preset names: "
                                        f"{PRESETS}), each "
                                        "optionally FILE:key=value,key=value for an ablation.",
                                        metavar="ENTRY"),
    seeds: str = typer.Option("0-9", "--seeds", help="Training seeds, e.g. 0-9 or 1,4,7."),
    episodes: int = typer.Option(None, "--episodes", "-n", min=1,
                                 help="Episodes per run (default: each file's episodes.count)."),
    starts: int = typer.Option(None, "--starts", min=1,
                               help="Evaluation starts per seed (default: evaluation.starts)."),
    runs_dir: Path = typer.Option(Path("runs"), "--runs-dir", help="Where run folders go."),
    json_out: bool = typer.Option(False, "--json", help="Print the rows as one JSON object."),
    eval_every: int = typer.Option(None, "--eval-every", min=1, help="Greedy evaluation every "
                                   "N episodes during training [default: a twentieth of the "
                                   "episodes]."),
    eval_starts: int = typer.Option(None, "--eval-starts", min=1, help="Starts of that "
                                    "evaluation [default: evaluation.eval_starts, 20]."),
    storage: str = typer.Option(None, "--storage", help="Share the (experiment, seed) cells "
                                "with every process given the same Optuna storage URL and "
                                "--study-name (postgresql://..., sqlite:///FILE, journal:FILE)."),
    study_name: str = typer.Option(None, "--study-name", help="With --storage: the shared "
                                   "study's name (required)."),
    jobs: int = typer.Option(None, "--jobs", "-j", min=1, help="Worker processes here "
                             "(default: one per core; with --storage: 1)."),
    memory_limit: str = MEMORY_LIMIT,
) -> None:
    """Train and evaluate each experiment over seeds; print one comparison table."""
    from forcerl_cli.experiments.study import (
        format_rows,
        format_speed,
        parse_entry,
        with_eval_overrides,
    )
    from forcerl_cli.runs.folder import RunStatus
    from forcerl_cli.runs.groups import parse_seeds

    parsed = [parse_entry(e) for e in entries]
    for entry in parsed:
        refuse_spatial(entry.config(), "forcerl study")
    seed_list = parse_seeds(seeds)

    def say(msg: str) -> None:
        typer.echo(msg, err=True)

    progress = None if json_out else say  # progress lines on stderr, none with --json

    parsed = with_eval_overrides(parsed, eval_every, eval_starts)
    if not json_out:
        kernel_cache.announce()  # the workers compile the kernels
    if storage:
        from forcerl_cli.errors import ConfigError
        from forcerl_cli.experiments.optuna_storage import require_optuna
        from forcerl_cli.experiments.study_cells import run_cells_distributed

        require_optuna("forcerl study --storage")
        if not study_name:
            raise ConfigError("--storage needs --study-name NAME (the same in every worker)")
        try:
            folder, rows = run_cells_distributed(parsed, seed_list, runs_dir, storage,
                                                 study_name, starts, episodes, jobs=jobs or 1,
                                                 progress=progress, command=command_line())
        except KeyboardInterrupt:
            typer.echo("interrupted: the running cells are queued again (their runs kept "
                       "their checkpoints); the same command continues the study", err=True)
            raise typer.Exit(code=130) from None
    else:
        from forcerl_cli.experiments.study_cells import run_cells_local

        folder, rows = run_cells_local(parsed, seed_list, runs_dir, starts, episodes,
                                       workers=jobs, progress=progress,
                                       command=command_line())
    if json_out:
        status = RunStatus.of_all([r.get("status") for r in rows]) \
            if len(rows) == len(parsed) else RunStatus.INTERRUPTED
        emit_json({"study": str(folder), "status": status.value, "rows": rows})
        return
    typer.echo(format_rows(rows))
    done = [r for r in rows if "episodes_to_95" in r]
    if done:
        typer.echo("\nlearning speed (greedy evaluation during training; IQM over seeds, 95 % "
                   "bootstrap interval):")
        typer.echo(format_speed(done))
    if len(rows) < len(parsed) or any(r.get("status") == RunStatus.INTERRUPTED for r in rows):
        typer.echo(f"interrupted after {len(rows)} of {len(parsed)} entries: the running "
                   "seeds saved their checkpoints (not evaluated), seeds not begun are at "
                   "episode 0 in their groups; the same command continues the study")
    typer.echo(f"study: {folder / 'study.json'}")
    if (folder / "success_curves.png").exists():
        typer.echo(f"curves: {folder / 'success_curves.png'}")
