"""``forcerl sweep``: hyperparameter search on Optuna; ``sweep show``, ``sweep best``."""

from __future__ import annotations

from pathlib import Path

import typer

from forcerl_cli.sim import kernel_cache

from .common import (
    PRESETS,
    command_line,
    emit_json,
    plain_path,
    refuse_spatial,
    user_errors,
)

ACTIONS = ("show", "best")


@user_errors
def sweep(
    args: list[str] = typer.Argument(
        ..., help=f"EXPERIMENT [key=value ...] to sweep (a file or preset name: {PRESETS}); or "
        "'show NAME' (best trials, importances, figures) or 'best NAME --out best.yaml'.",
        metavar="EXPERIMENT"),
    space: Path = typer.Option(None, "--space", help="Space file: dotted keys with "
                               "distributions, e.g. 'learning.alpha: {low: 0.05, high: 0.5}'."),
    trials: int = typer.Option(20, "--trials", min=1, help="Trials of the study in total "
                               "(shared by every worker on the same storage)."),
    storage: str = typer.Option(None, "--storage", help="Optuna storage: sqlite:///FILE, "
                                "postgresql://user@host/db, journal:FILE (default: an SQLite "
                                "file in the sweep folder)."),
    study_name: str = typer.Option(None, "--study-name", help="Default: EXPERIMENT-SPACE."),
    seeds: str = typer.Option("0-4", "--seeds", help="Training seeds every trial runs."),
    jobs: int = typer.Option(1, "--jobs", "-j", min=1, help="Worker processes here."),
    objective: str = typer.Option("success", "--objective", help="success (mean greedy "
                                  "success; ties: fewer episodes to 95 %), lower95 (lower end "
                                  "of the seeds' t-interval) or episodes95 (fewest episodes "
                                  "to 95 %)."),
    pruner: str = typer.Option("median", "--pruner", help="median, halving or none."),
    rung: int = typer.Option(50, "--rung", min=1, help="Episodes between the evaluations "
                             "that the pruner sees."),
    rung_starts: int = typer.Option(100, "--rung-starts", min=1, help="Evaluation starts of "
                                    "the intermediate rungs (the last: evaluation.starts)."),
    heartbeat: float = typer.Option(10.0, "--heartbeat", min=1.0, help="Seconds between a "
                                    "running trial's heartbeats; silent 3x as long = failed."),
    out: Path = typer.Option(None, "--out", callback=plain_path,
                             help="sweep best: the experiment file to write."),
    top: int = typer.Option(10, "--top", min=1, help="sweep show: rows of the best table."),
    runs_dir: Path = typer.Option(Path("runs"), "--runs-dir",
                                  help="Sweeps go to RUNS_DIR/sweeps/NAME/."),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="No line per trial."),
    json_out: bool = typer.Option(False, "--json", help="Print the summary as one JSON object."),
) -> None:
    """Search an experiment's hyperparameters with Optuna over seed groups.

    Several processes (on several machines, with a PostgreSQL --storage) given the same
    --storage and --study-name share one study; `optuna-dashboard URL` shows it live.
    """
    from forcerl_cli.errors import ConfigError
    from forcerl_cli.experiments.optuna_storage import require_optuna

    require_optuna("forcerl sweep")
    if args[0] in ACTIONS:
        if len(args) != 2:
            raise ConfigError(f"usage: forcerl sweep {args[0]} NAME [--storage URL]")
        _report(args[0], args[1], storage, runs_dir, out, top, json_out)
        return
    _check_experiment(args[0])
    if space is None:
        raise ConfigError("--space FILE is required to run a sweep")
    from forcerl_cli.config import load_experiment
    from forcerl_cli.experiments.optuna_storage import default_url
    from forcerl_cli.experiments.space import load_space
    from forcerl_cli.experiments.sweep import OBJECTIVES, PRUNERS, SweepSpec
    from forcerl_cli.runs.groups import parse_seeds

    from .common import split_experiment_args

    _check_choice("objective", objective, OBJECTIVES)
    _check_choice("pruner", pruner, PRUNERS)
    path, overrides = split_experiment_args(args)
    cfg = load_experiment(path, overrides)
    refuse_spatial(cfg, "forcerl sweep")
    sp = load_space(space, cfg.to_mapping())
    for o in sp.replaces(overrides):
        typer.echo(f"warning: the space {space} searches {o.partition('=')[0].strip()}: each "
                   f"trial's value replaces the override {o}", err=True)
    seed_list = parse_seeds(seeds)
    name = study_name or f"{cfg.name}-{Path(space).stem}"
    if not name or "/" in name:
        raise ConfigError(f"--study-name {name!r}: must be non-empty, without '/'")
    folder = Path(runs_dir) / "sweeps" / name
    folder.mkdir(parents=True, exist_ok=True)
    url = storage or default_url(folder)
    spec = SweepSpec(base=cfg.to_mapping(), space=sp, seeds=tuple(seed_list),
                     objective=objective, pruner=pruner, rung=rung, rung_starts=rung_starts,
                     trials=trials, folder=str(folder), heartbeat=heartbeat,
                     command=command_line())

    _run(spec, url, name, jobs=jobs, quiet=quiet, json_out=json_out)


def _run(spec, url: str, name: str, jobs: int, quiet: bool, json_out: bool) -> None:
    """Run the sweep ``spec`` (a ``SweepSpec``) here and print its summary."""
    from forcerl_cli.experiments.optuna_storage import redact
    from forcerl_cli.experiments.sweep import run_sweep
    from forcerl_cli.experiments.sweep_report import best_table, summary

    def say(msg: str) -> None:
        if not quiet and not json_out:
            typer.echo(msg, err=True)

    header = (f"sweep {name!r} in {redact(url)}: {spec.trials} trials of {len(spec.seeds)} "
              f"seeds, {jobs} worker{'s' if jobs > 1 else ''} here")
    if not quiet:
        kernel_cache.announce()  # the workers compile the kernels
    try:
        study = run_sweep(spec, url, name, jobs=jobs, say=say, quiet=quiet or json_out,
                          header=header)
    except KeyboardInterrupt:
        typer.echo("interrupted: the running trials are marked failed; the same command "
                   "continues the sweep", err=True)
        raise typer.Exit(code=130) from None
    if json_out:
        emit_json(summary(study) | {"storage": redact(url), "folder": spec.folder})
        return
    typer.echo(best_table(study, top=5))
    typer.echo(f"show: forcerl sweep show {name} --storage {redact(url)}\n"
               f"best: forcerl sweep best {name} --storage {redact(url)} --out best.yaml")


def _check_choice(option: str, value: str, valid: tuple[str, ...]) -> None:
    from forcerl_cli.errors import ConfigError

    if value not in valid:
        raise ConfigError(f"--{option} {value!r}: must be one of {', '.join(valid)}")


def _check_experiment(first: str) -> None:
    """Refuse a first word that is neither an action, an experiment file, a preset nor an
    override, suggesting the nearest action or preset (``shwo`` -> ``show``)."""
    from forcerl_cli.config import preset_names, read_yaml, resolve_experiment
    from forcerl_cli.errors import ConfigError, suggest

    path = resolve_experiment(first)
    if "=" in first or path.exists():
        return
    if path.suffix or len(path.parts) > 1:  # a file name: "no such experiment file"
        read_yaml(path)
    hint = suggest(first, [*ACTIONS, *preset_names()], "", cutoff=0.6)
    raise ConfigError(f"sweep {first!r}: neither show, best, an experiment file nor a preset "
                      f"({PRESETS}){hint}")


def _report(action: str, name: str, storage: str | None, runs_dir: Path, out: Path | None,
            top: int, json_out: bool) -> None:
    from forcerl_cli.errors import ConfigError
    from forcerl_cli.experiments.optuna_storage import default_url, redact
    from forcerl_cli.experiments.sweep import load_study, state_counts
    from forcerl_cli.experiments.sweep_report import (
        IMPORTANCE,
        best_experiment,
        best_table,
        best_yaml,
        importances,
        save_figures,
        summary,
    )
    from forcerl_cli.io.storage import write_text_atomic

    folder = Path(runs_dir) / "sweeps" / name
    if storage is None and not (folder / "sweep.db").exists():
        raise ConfigError(f"no sweep {name!r} in {folder.parent} (give --storage URL)")
    url = storage or default_url(folder)
    study = load_study(url, name)
    if action == "best":
        if out is None:
            raise ConfigError("sweep best: --out FILE.yaml is required")
        cfg, trial = best_experiment(study)
        write_text_atomic(out, best_yaml(study, cfg, trial))
        if json_out:
            emit_json({"out": str(out), "trial": trial.number, "value": trial.value,
                       "params": trial.params})
        else:
            typer.echo(f"best trial {trial.number} (value {trial.value:.5f}) -> {out}\n"
                       f"train it: forcerl train {out}")
        return
    from forcerl_cli.experiments.optuna_storage import reap_dead_trials

    reap_dead_trials(study)
    figures = save_figures(study, folder / "figures")
    if json_out:
        emit_json(summary(study, top) | {"figures": [str(f) for f in figures]})
        return
    counts = ", ".join(f"{k.lower()} {v}" for k, v in sorted(state_counts(study).items()))
    typer.echo(f"study {name!r} in {redact(url)}: {counts}")
    typer.echo(best_table(study, top))
    imp = importances(study)
    if imp:
        typer.echo(f"importances ({IMPORTANCE}): "
                   + ", ".join(f"{k} {v:.2f}" for k, v in imp.items()))
    for f in figures:
        typer.echo(f"figure: {f}")
