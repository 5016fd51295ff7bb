"""``forcerl train --seeds``: one run per seed in a seed group (called from ``train``)."""

from __future__ import annotations

from pathlib import Path

import typer

from forcerl_cli.io.outputs import OutputOptions
from forcerl_cli.sim import kernel_cache

from .common import command_line, emit_json, load_from_args, refuse_spatial
from .sinks import warn_untraced_episodes


def train_group_command(args: list[str] | None, seeds: str, episodes: int | None,
                        runs_dir: Path, json_out: bool, quiet: bool,
                        outputs: OutputOptions) -> None:
    from forcerl_cli.learners.select import is_tabular
    from forcerl_cli.runs.folder import RunStatus
    from forcerl_cli.runs.groups import parse_seeds, train_group

    cfg = load_from_args(args)
    refuse_spatial(cfg, "--seeds")
    seed_list = parse_seeds(seeds)
    n = episodes or cfg.episodes.count
    warn_untraced_episodes(outputs, 0, n, tabular=is_tabular(cfg))
    if not quiet and not json_out:
        typer.echo(f"training {cfg.name} for {n} episodes, seeds {seeds} "
                   f"({len(seed_list)} runs)", err=True)
    kernel_cache.announce()  # the workers compile the kernels
    group, summaries = train_group(cfg, seed_list, runs_dir, n, command_line(),
                                   outputs=outputs)
    status = RunStatus.of_all(s["status"] for s in summaries)
    if json_out:
        emit_json({"group": str(group), "status": status.value, "runs": summaries})
        return
    for s in summaries:
        rate = s["training_success_last_100"]
        greedy = s.get("greedy_success")
        typer.echo(f"seed {s['seed']}: {s['status']}, {s['episodes_done']} episodes in "
                   f"{s['train_seconds']:.2f} s, training success (last 100, exploring) "
                   f"{'-' if rate is None else f'{rate:.0%}'}, greedy "
                   f"{'-' if greedy is None else f'{greedy:.0%}'}  {s['run_dir']}")
    if status != RunStatus.COMPLETED:
        typer.echo(f"group: {group}\ninterrupted: every seed saved its checkpoint; continue a "
                   "seed with: forcerl resume RUN (evaluate GROUP refuses mixed budgets unless "
                   "--allow-mixed-budgets)")
        return
    typer.echo(f"group: {group}\nevaluate with: forcerl evaluate {group}")
