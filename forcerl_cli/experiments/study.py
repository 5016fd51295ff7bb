"""Studies: several experiments (or ablations of one) trained and evaluated over seeds.

Each entry is an experiment file with optional overrides, written ``FILE`` or
``FILE:key=value,key=value`` (a preset name such as ``thesis`` works for FILE).  For every
entry ``run_study`` trains a seed group (``groups.train_group``), evaluates its greedy
policy on the same random starts for every seed (``evalrun.run_evaluation``) and collects
one row: mean success with a 95 % t-interval over seeds, episodes, simulated training time
and wall time.  The rows go to ``runs/studies/<timestamp>/study.json``.

Ctrl-C, SIGTERM or SIGHUP stops the study: the seed group in training stops every worker
(``groups.train_group``), its row records each seed's real ``episodes_done`` and is not
evaluated, later entries are skipped, and ``study.json`` says ``status: interrupted``.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from forcerl_cli.config import ExperimentConfig, load_experiment, resolve_experiment
from forcerl_cli.errors import ConfigError


@dataclass(frozen=True, slots=True)
class StudyEntry:
    label: str
    path: Path
    overrides: tuple[str, ...]

    def config(self) -> ExperimentConfig:
        return load_experiment(self.path, self.overrides)


def parse_entry(text: str) -> StudyEntry:
    """``'experiments/fast.yaml:learning.velocity_bins=0'`` -> a labelled entry."""
    file, _, rest = text.partition(":")
    path = resolve_experiment(file)
    if not path.exists():
        raise ConfigError(f"study entry {text!r}: no such experiment file {file!r}")
    overrides = tuple(o for o in rest.split(",") if o) if rest else ()
    label = path.stem + (f" [{', '.join(overrides)}]" if overrides else "")
    return StudyEntry(label, path, overrides)


def run_entry(entry: StudyEntry, seeds: list[int], runs_dir: Path, n_starts: int | None,
              episodes: int | None) -> dict[str, Any]:
    """Train and evaluate one entry over ``seeds``; return its row."""
    from forcerl_cli.experiments.evaluate_runs import EvalRequest, run_evaluation
    from forcerl_cli.experiments.groups import train_group

    cfg = entry.config()
    n = episodes or cfg.episodes.count
    t0 = time.perf_counter()
    group, summaries = train_group(cfg, seeds, runs_dir, n)
    if any(x["status"] != "completed" for x in summaries):
        done = [x["episodes_done"] for x in summaries]
        return {"label": entry.label, "experiment": cfg.name, "overrides": list(entry.overrides),
                "group": str(group), "seeds": seeds, "status": "interrupted",
                "episodes": n, "episodes_done_per_seed": done,
                "wall_seconds": time.perf_counter() - t0}
    report = run_evaluation(EvalRequest(run_dir=group, n_starts=n_starts))
    g = report.group
    if g is None:  # run_evaluation of a group folder always gives one
        raise RuntimeError(f"{group}: not evaluated as a seed group")
    sim_seconds = n * cfg.episodes.steps * cfg.simulation.step_duration
    return {
        "label": entry.label,
        "experiment": cfg.name,
        "overrides": list(entry.overrides),
        "group": str(group),
        "seeds": seeds,
        "episodes": n,
        "success_mean": g.mean_success_rate,
        "success_ci95": list(g.mean_success_ci95),
        "success_per_seed": [r.result.success_rate for r in g.seeds],
        "n_starts": g.n_starts,
        "simulated_seconds_max": sim_seconds,
        "simulated_seconds": sum(x["substeps"] for x in summaries) / len(summaries)
        * cfg.simulation.dt,
        "train_seconds_per_seed": sum(x["train_seconds"] for x in summaries) / len(summaries),
        "wall_seconds": time.perf_counter() - t0,
        "status": "completed",
    }


def run_study(entries: list[StudyEntry], seeds: list[int], runs_dir: Path,
              n_starts: int | None = None, episodes: int | None = None,
              progress: Any = None) -> tuple[Path, list[dict[str, Any]]]:
    """Run every entry; write ``study.json``; return its folder and the rows."""
    from forcerl_cli.experiments.runner import stop_on_sigint
    from forcerl_cli.io import storage

    for e in entries:  # fail on a bad entry before training anything
        e.config()
    rows = []
    with stop_on_sigint() as stop:  # a signal between groups (or while evaluating) stops too
        for e in entries:
            if progress:
                progress(f"{e.label}: training {len(seeds)} seeds")
            rows.append(run_entry(e, seeds, runs_dir, n_starts, episodes))
            if stop[0] or rows[-1]["status"] != "completed":
                break
    status = "completed" if len(rows) == len(entries) and all(
        r["status"] == "completed" for r in rows) else "interrupted"
    folder = storage.new_stamped_dir(Path(runs_dir) / "studies")
    storage.write_text_atomic(folder / "study.json", json.dumps(
        {"seeds": seeds, "command": storage.command_line(), "status": status,
         "entries": [e.label for e in entries], "rows": rows}, indent=2) + "\n")
    return folder, rows


def format_rows(rows: list[dict[str, Any]]) -> str:
    """The comparison table as Markdown (pastes into the README)."""
    head = ("| experiment | success, mean of seeds | 95 % interval | episodes | "
            "simulated time per run | train time per run | wall time |")
    lines = [head, "|---|---|---|---|---|---|---|"]
    for r in rows:
        if r.get("status") == "interrupted":
            done = r["episodes_done_per_seed"]
            lines.append(f"| {r['label']} | interrupted | - | {min(done):,}-{max(done):,} of "
                         f"{r['episodes']:,} (per seed: {', '.join(map(str, done))}) | - | - "
                         f"| {r['wall_seconds']:.1f} s |")
            continue
        lo, hi = r["success_ci95"]
        lines.append(
            f"| {r['label']} | {r['success_mean']:.1%} | {lo:.1%}-{hi:.1%} | {r['episodes']:,} "
            f"| {r['simulated_seconds']:,.0f} s | {r['train_seconds_per_seed']:.2f} s "
            f"| {r['wall_seconds']:.1f} s |")
    return "\n".join(lines)
