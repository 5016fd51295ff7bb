"""The figures of a seed group (``forcerl report GROUP``): every seed's own figures in its
run folder (``figures.make_figures``), and the seeds together in ``GROUP/figures/``:

==================  =================================================================
learning_curves.png  each seed's filtered learning curve (thin), their median and the
                     band from the lowest to the highest seed, episode by episode
eval_curves.png      the same of the greedy success during training (``evaluations.csv``),
                     row by row (the mean episode of the row on the x axis, as
                     ``forcerl study`` aligns them); only when the seeds have evaluations
==================  =================================================================

The seeds are compared where all of them have data: up to the shortest seed's episodes (or
evaluations), which the legend says when the seeds differ.  A seed without any (one that
never started) is left out of that figure, and ``left_out`` says so.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from forcerl_cli.evaluation.protocol import THESIS_START, EvaluationResult
from forcerl_cli.viz.figures import (
    FIGURES_DIR,
    _curve_with_interval,
    _plt,
    _save,
    _success_axes,
    make_figures,
)

LEARNING_FILE = "learning_curves.png"
EVAL_FILE = "eval_curves.png"


@dataclass
class GroupFigures:
    files: list[Path] = field(default_factory=list)
    """the group's figures"""
    seeds: list[tuple[Path, list[Path], EvaluationResult]] = field(default_factory=list)
    """per seed: its run folder, its figures, its test from the start"""
    left_out: list[str] = field(default_factory=list)
    """one line per seed a group figure leaves out, and why"""


def group_figures(group: Path, manifest: dict, runs: list[Path],
                  start: tuple[float, float] = THESIS_START,
                  hold_force: float | None = None, trust_pickles: bool = False
                  ) -> GroupFigures:
    """Each seed's figures (with the test from ``start``), then the group's; ``manifest``
    and ``runs`` as ``runs.groups.group_runs`` reads them (``trust_pickles``:
    ``make_figures``)."""
    from forcerl_cli.config import load_experiment
    from forcerl_cli.io import storage
    from forcerl_cli.runs.evaluations import read_evaluations

    got = GroupFigures()
    curves, evals = {}, {}
    for run in runs:
        files, result = make_figures(run, start, hold_force, trust_pickles)
        got.seeds.append((run, files, result))
        done = int(storage.read_run_json(run).get("episodes_done", 0))
        curves[run.name] = storage.read_episodes(run, done)
        evals[run.name] = read_evaluations(run)
    out = Path(group) / FIGURES_DIR
    out.mkdir(exist_ok=True)
    name = manifest.get("experiment", Path(group).name)
    cfg = load_experiment(runs[0] / storage.CONFIG_FILE)
    for data, path, what in ((curves, LEARNING_FILE, "episodes"),
                             (evals, EVAL_FILE, "evaluations during training")):
        have = {k: v for k, v in data.items() if len(v["episode"])}
        got.left_out += [f"{k}: has no {what}: left out of {path}" for k in data if k not in have]
        if not have:
            continue
        title = f"{name}, {len(have)} seeds"
        if path == LEARNING_FILE:
            got.files.append(_spread_figure(
                [v["episode"] for v in have.values()], [v["filtered"] for v in have.values()],
                out / path, f"{title}: learning curves",
                f"filtered step reward, lambda = {cfg.episodes.filter_lambda:g} [m]",
                x1=cfg.wall.x1))
        else:
            n = int(next(iter(have.values()))["n_starts"][-1])
            got.files.append(_spread_figure(
                [v["episode"] for v in have.values()],
                [v["success_rate"] for v in have.values()], out / path,
                f"{title}: greedy success during training ({n} starts)",
                "greedy success rate"))
    return got


def _spread_figure(xs: list[np.ndarray], ys: list[np.ndarray], path: Path, title: str,
                   ylabel: str, x1: float | None = None) -> Path:
    """Thin seed curves, their median and min-max band over the rows all seeds have; a
    success rate, or with ``x1`` the learning curve (the wall's first stage drawn)."""
    plt = _plt()
    m = min(len(y) for y in ys)
    x = np.mean([np.asarray(v[:m], dtype=float) for v in xs], axis=0)
    y = np.array([np.asarray(v[:m], dtype=float) for v in ys])
    fig, ax = plt.subplots(figsize=(7, 3.8))
    for i, v in enumerate(y):
        ax.plot(x, v, color="C0", lw=0.6, alpha=0.35, label="seeds" if i == 0 else None)
    cut = " (up to the shortest seed)" if any(len(v) > m for v in ys) else ""
    _curve_with_interval(ax, x, np.median(y, axis=0), y.min(axis=0), y.max(axis=0), "C0",
                         f"median of {len(ys)} seeds{cut}", "lowest to highest seed")
    if x1 is None:  # a success rate
        _success_axes(ax, x, ylabel)
    else:  # the learning curve: the largest tool x, beside the wall's first stage
        ax.axhline(x1, color="k", lw=0.8, ls=":", label=f"x1 = {x1:g} m")
        ax.set_xlabel("episode")
        ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=10)
    ax.legend(fontsize=8, loc="best")
    return _save(plt, fig, path)
