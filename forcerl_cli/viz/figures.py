"""The thesis's figures of a run (``forcerl report``), drawn with matplotlib (Agg).

=====================  =========================================================  ========
file                   what                                                       thesis
=====================  =========================================================  ========
guide_actions.png      guide-action direction over the (q1, q2) bins              Fig. 5.1
contact_force.png      contact force Fx, Fy over time, test from the start        Fig. 5.2
tool_xy_time.png       tool x(t) and y(t) with the wall stages                    Fig. 5.3
tool_path.png          x-y path with both wall stages and the arm                 Fig. 5.4
learning_curve.png     mean step reward per episode and both filtered curves      Fig. 5.5
force_convergence.png  contact force after the hand-over (only with hold force)   -
=====================  =========================================================  ========
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from forcerl_cli.config import ExperimentConfig
from forcerl_cli.evaluation.protocol import (
    THESIS_START,
    EvaluationResult,
    Trace,
    evaluate,
    parse_policy,
)
from forcerl_cli.rl.learning import table_view
from forcerl_cli.sim.actions import action_angle
from forcerl_cli.sim.model import forward_kinematics

FIGURES_DIR = "figures"


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plt.rcParams.update({"figure.dpi": 110, "axes.grid": True, "grid.alpha": 0.3,
                         "font.size": 10})
    return plt


def _save(plt: Any, fig: Any, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def _events(ax, trace: Trace) -> None:
    styles = {"first_contact_s": ("first contact", "tab:gray"),
              "recess_s": ("recess entered", "tab:purple"),
              "success_s": ("success", "tab:green"), "handover_s": ("hand-over", "tab:red")}
    for key, (label, colour) in styles.items():
        t = trace.events.get(key)
        if t is not None:
            ax.axvline(t, color=colour, ls=":", lw=1.2, label=label)


def guide_heatmap(cfg: ExperimentConfig, guide: np.ndarray, visits: np.ndarray, path: Path,
                  title: str) -> Path:
    """Fig. 5.1: the guide action's direction [deg] per (q1, q2) bin; white = never updated.

    With ``learning.state: tool_position`` the bins are tool (x, y) cells, drawn in the plane
    with both wall stages.
    """
    plt = _plt()
    n = cfg.position_bins
    g = table_view(cfg, guide)
    v = table_view(cfg, visits).sum(axis=-1)
    if g.ndim == 4:  # velocity bins: show the bin of zero velocity
        mid = cfg.learning.velocity_bins // 2
        g, v = g[:, :, mid, mid], v[:, :, mid, mid]
    deg = np.degrees([[action_angle(int(a), cfg.control.n_actions) for a in row] for row in g])
    deg = np.ma.masked_where(v == 0, deg)
    fig, ax = plt.subplots(figsize=(6.4, 5.2))
    # hsv is cyclic: -180 and +180 deg look the same
    cmap = plt.get_cmap("hsv").with_extremes(bad="white")
    if cfg.learning.state == "tool_position":
        x0, y0 = cfg.tool_grid_origin
        w = cfg.learning.tool_bin_width
        im = ax.pcolormesh(x0 + w * np.arange(n + 1), y0 + w * np.arange(n + 1), deg.T,
                           cmap=cmap, vmin=-180, vmax=180)
        fig.colorbar(im, ax=ax, ticks=range(-180, 181, 45)).set_label(
            "guide force direction theta [deg] (0 = +x)")
        wall = cfg.wall
        reach = cfg.arm.reach
        for sign in (1, -1):
            ax.plot([wall.x1, wall.x1], [sign * wall.gap_half, sign * reach], "k-", lw=2)
            ax.plot([wall.x1, wall.x2], [sign * wall.gap_half] * 2, "k-", lw=2)
        ax.plot([wall.x2, wall.x2], [-wall.gap_half, wall.gap_half], "k-", lw=2)
        t = np.linspace(0, 2 * math.pi, 200)
        ax.plot(reach * np.cos(t), reach * np.sin(t), "k:", lw=0.8)
        ax.set_aspect("equal")
        ax.set_xlabel("tool x [m]")
        ax.set_ylabel("tool y [m]")
        ax.set_title(f"{title}: guide action per tool cell (white: never updated)", fontsize=10)
        return _save(plt, fig, path)
    edges = -math.pi + 2 * math.pi * np.arange(n + 1) / n
    im = ax.pcolormesh(edges, edges, deg.T, cmap=cmap, vmin=-180, vmax=180)
    cb = fig.colorbar(im, ax=ax, ticks=range(-180, 181, 45))
    cb.set_label("guide force direction theta [deg] (0 = +x)")
    qq = np.linspace(-math.pi, math.pi, 200)
    Q1, Q2 = np.meshgrid(qq, qq, indexing="ij")
    X = cfg.arm.l1 * np.cos(Q1) + cfg.arm.l2 * np.cos(Q1 + Q2)
    cs = ax.contour(Q1, Q2, X, levels=[cfg.episodes.start_x_min, cfg.wall.x1],
                    colors=["k", "k"], linestyles=["--", "-"], linewidths=1)
    ax.clabel(cs, fmt={cfg.episodes.start_x_min: "x = start_x_min", cfg.wall.x1: "x = x1"},
              fontsize=8)
    ax.set_xlabel("q1 [rad]")
    ax.set_ylabel("q2 [rad]")
    ax.set_title(f"{title}: guide action per state (white: never updated)", fontsize=10)
    return _save(plt, fig, path)


def contact_force(trace: Trace, path: Path, title: str) -> Path:
    """Fig. 5.2: contact force components the tool applies to the wall over time."""
    plt = _plt()
    r = trace.record
    fig, ax = plt.subplots(figsize=(7, 3.8))
    ax.plot(r["t"], r["fx"], label="Fx (wall normal)", lw=1)
    ax.plot(r["t"], r["fy"], label="Fy", lw=1)
    _events(ax, trace)
    ax.set_xlabel("time t [s]")
    ax.set_ylabel("contact force [N]")
    ax.set_title(f"{title}: contact force", fontsize=10)
    ax.legend(fontsize=8, loc="upper left")
    return _save(plt, fig, path)


def tool_xy_time(cfg: ExperimentConfig, trace: Trace, path: Path, title: str) -> Path:
    """Fig. 5.3: tool x(t) and y(t) with the wall stages and the opening."""
    plt = _plt()
    r, w = trace.record, cfg.wall
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(7, 5), sharex=True)
    ax1.plot(r["t"], r["x"], lw=1.2, label="tool x")
    ax1.axhline(w.x1, color="k", lw=1, label=f"stage 1, x1 = {w.x1:g} m")
    ax1.axhline(w.x2, color="k", ls="--", lw=1, label=f"stage 2, x2 = {w.x2:g} m")
    ax1.set_ylabel("x [m]")
    _events(ax1, trace)
    ax1.legend(fontsize=8, loc="lower right")
    ax2.plot(r["t"], r["y"], lw=1.2, color="tab:orange", label="tool y")
    for s in (1, -1):
        ax2.axhline(s * w.gap_half, color="k", ls=":", lw=1,
                    label=f"opening |y| < {w.gap_half:g} m" if s == 1 else None)
    ax2.set_ylabel("y [m]")
    ax2.set_xlabel("time t [s]")
    ax2.legend(fontsize=8, loc="upper right")
    ax1.set_title(f"{title}: tool position", fontsize=10)
    return _save(plt, fig, path)


def tool_path(cfg: ExperimentConfig, trace: Trace, path: Path, title: str) -> Path:
    """Fig. 5.4: the x-y path of the tool, both wall stages and the arm at start and end."""
    plt = _plt()
    r, w, a = trace.record, cfg.wall, cfg.arm
    fig, ax = plt.subplots(figsize=(6.4, 6.0))
    reach = a.reach
    wall = dict(color="k", lw=3, solid_capstyle="butt")
    ax.plot([w.x1, w.x1], [w.gap_half, reach], **wall, label="stage 1")
    ax.plot([w.x1, w.x1], [-reach, -w.gap_half], **wall)
    ax.plot([w.x2, w.x2], [-w.gap_half, w.gap_half], color="tab:brown", lw=3,
            label="stage 2 (recess floor)")
    side = "-" if w.side_walls else ":"
    for s in (1, -1):
        ax.plot([w.x1, w.x2], [s * w.gap_half] * 2, color="tab:brown", ls=side, lw=1.5)
    ax.plot(r["x"], r["y"], lw=1.2, label="tool path")
    for k, (label, style) in ((0, ("arm at start", "0.6")), (-1, ("arm at end", "tab:blue"))):
        q = np.array([r["q1"][k], r["q2"][k]])
        elbow = (a.l1 * math.cos(q[0]), a.l1 * math.sin(q[0]))
        tip = forward_kinematics(a, q)
        ax.plot([0, elbow[0], tip[0]], [0, elbow[1], tip[1]], "o-", color=style, lw=2,
                ms=4, label=label)
    ax.add_patch(plt.Circle((0, 0), reach, fill=False, ls="--", color="0.7", lw=0.8))
    ax.set_aspect("equal")
    ax.set_xlim(-0.1, reach + 0.05)
    ax.set_ylim(-reach, reach)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(f"{title}: tool path", fontsize=10)
    ax.legend(fontsize=8, loc="lower left")
    return _save(plt, fig, path)


def learning_curve(episodes: dict[str, np.ndarray], cfg: ExperimentConfig, path: Path,
                   title: str) -> Path:
    """The learning curve: mean step reward per episode and the two exponential filters."""
    plt = _plt()
    e = episodes
    fig, ax = plt.subplots(figsize=(7, 3.8))
    ax.plot(e["episode"], e["mean_reward"], ".", ms=1.5, color="0.7", label="episode mean")
    ax.plot(e["episode"], e["filtered"], lw=1.5,
            label=f"filtered, lambda = {cfg.episodes.filter_lambda:g}")
    ax.plot(e["episode"], e["filtered_heavy"], lw=1.5,
            label=f"filtered, lambda = {cfg.episodes.filter_lambda_heavy:g}")
    ax.axhline(cfg.wall.x1, color="k", lw=0.8, ls=":", label=f"x1 = {cfg.wall.x1:g} m")
    ax.set_xlabel("episode")
    ax.set_ylabel("mean step reward: largest tool x [m]")
    ax.set_title(f"{title}: learning curve", fontsize=10)
    ax.legend(fontsize=8, loc="lower right")
    return _save(plt, fig, path)


def eval_curve(evals: dict[str, np.ndarray], path: Path, title: str) -> Path:
    """Greedy success during training (``evaluations.csv``) against episodes, with the
    95 % Wilson interval of each evaluation: a band through two or more points, an error
    bar on a single one."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 3.8))
    e = evals
    n = int(e["n_starts"][-1]) if len(e["n_starts"]) else 0
    _curve_with_interval(ax, e["episode"], e["success_rate"], e["ci_low"], e["ci_high"],
                           "C0", f"greedy success, {n} starts", "95 % Wilson interval")
    _success_axes(ax, e["episode"], "greedy success rate")
    ax.set_title(f"{title}: evaluation during training", fontsize=10)
    ax.legend(fontsize=8, loc="lower right")
    return _save(plt, fig, path)


def _curve_with_interval(ax: Any, x: np.ndarray, y: np.ndarray, lo: np.ndarray,
                           hi: np.ndarray, color: str, label: str, band_label: str) -> None:
    """A curve with its interval: a band for two or more points, else an error bar (a band
    through one point draws nothing, and its legend entry would name nothing)."""
    if len(x) >= 2:
        ax.fill_between(x, lo, hi, color=color, alpha=0.2, lw=0, label=band_label)
        ax.plot(x, y, "o-" if len(x) <= 50 else "-", color=color, ms=3, lw=1.5, label=label)
    elif len(x) == 1:
        ax.errorbar(x, y, yerr=[y - lo, hi - y], fmt="o", color=color, ms=4, capsize=4,
                    label=f"{label} ({band_label})")


def _success_axes(ax: Any, episodes: np.ndarray, ylabel: str) -> None:
    """Success axes from episode 0 to the last evaluation (a lone point stays in view)."""
    ax.set_ylim(-0.02, 1.02)
    last = float(np.max(episodes)) if len(episodes) else 1.0
    ax.set_xlim(0, last * 1.03)
    ax.set_xlabel("episode")
    ax.set_ylabel(ylabel)


def study_curves(rows: list[dict[str, Any]], path: Path) -> Path:
    """Every study entry's mean greedy success over seeds against episodes, in one figure
    (thin lines: the seeds)."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(8, 4.5))
    for i, r in enumerate(rows):
        c = r["curve"]
        color = f"C{i % 10}"
        for seed_curve in c["success_per_seed"]:
            ax.plot(c["episode"], seed_curve, color=color, lw=0.5, alpha=0.25)
        ax.plot(c["episode"], c["success_mean"], color=color, lw=2,
                label=f"{r['label']} ({len(c['success_per_seed'])} seeds)")
    for level in (0.5, 0.8, 0.95):
        ax.axhline(level, color="k", lw=0.6, ls=":")
    ax.set_ylim(-0.02, 1.02)
    ax.set_xlabel("episode")
    ax.set_ylabel("greedy success rate (mean of seeds)")
    ax.set_title("greedy success during training", fontsize=10)
    ax.legend(fontsize=7, loc="lower right")
    return _save(plt, fig, path)


def force_convergence(cfg: ExperimentConfig, trace: Trace, f_ref: float, path: Path,
                      title: str) -> Path:
    """The normal contact force after the hand-over to the force regulator."""
    plt = _plt()
    r = trace.record
    t0 = trace.events["handover_s"]
    mask = r["t"] >= t0 - 0.2
    band = cfg.evaluation.settle_band * f_ref
    fig, ax = plt.subplots(figsize=(7, 3.8))
    t = r["t"][mask] - t0
    ax.plot(t, r["fx"][mask], lw=1.2, label="Fx (wall normal)")
    ax.plot(t, r["fcx"][mask], lw=0.8, alpha=0.7, label="commanded normal force")
    ax.axhline(f_ref, color="k", lw=1, label=f"F_ref = {f_ref:g} N")
    ax.axhspan(f_ref - band, f_ref + band, color="tab:green", alpha=0.15,
               label=f"+-{100 * cfg.evaluation.settle_band:g} % band")
    ax.axvline(0, color="tab:red", ls=":", label="hand-over")
    ax.set_xlim(-0.2, min(float(t[-1]), 1.5))
    ax.set_xlabel("time after the hand-over [s]")
    ax.set_ylabel("force [N]")
    ax.set_title(f"{title}: force regulation after success", fontsize=10)
    ax.legend(fontsize=8, loc="upper right")
    return _save(plt, fig, path)


def make_figures(run_dir: Path, start: tuple[float, float] = THESIS_START,
                 hold_force: float | None = None, trust_pickles: bool = False
                 ) -> tuple[list[Path], EvaluationResult]:
    """Write every figure of a run into ``run_dir/figures``; returns the files and the test
    (an older SB3 run's pickles are loaded only with ``trust_pickles``)."""
    from forcerl_cli.io import storage
    from forcerl_cli.learners import qtable, sb3_files
    from forcerl_cli.runs.evaluations import read_evaluations

    run_dir = Path(run_dir)
    if sb3_files.is_sb3_run(run_dir):
        if hold_force is not None:
            from forcerl_cli.errors import EvaluationError

            raise EvaluationError(f"--hold-force {hold_force:g}: {run_dir} is an SB3 run, whose "
                                  "test keeps no trace to draw the force after the hand-over "
                                  "from; drop --hold-force")
        return _sb3_figures(run_dir, start, trust_pickles)
    cfg, agent, _ = qtable.load_run(run_dir)
    out = run_dir / FIGURES_DIR
    out.mkdir(exist_ok=True)
    title = f"{cfg.name} s{cfg.seed}, {agent.episodes_done} ep"
    result = evaluate(cfg, parse_policy("greedy", cfg.control.n_actions), guide=agent.guide,
                      starts=np.array([start]), hold_force=hold_force, trace="all")
    trace = result.traces[0]
    ttl = f"{title}, greedy from q = ({start[0]:g}, {start[1]:g})"
    files = [
        guide_heatmap(cfg, agent.guide, agent.visits, out / "guide_actions.png", title),
        contact_force(trace, out / "contact_force.png", ttl),
        tool_xy_time(cfg, trace, out / "tool_xy_time.png", ttl),
        tool_path(cfg, trace, out / "tool_path.png", ttl),
    ]
    episodes = storage.read_episodes(run_dir, agent.episodes_done)  # the checkpoint's rows
    if len(episodes["episode"]):
        files.append(learning_curve(episodes, cfg, out / "learning_curve.png", title))
    evals = read_evaluations(run_dir)
    if len(evals["episode"]):
        files.append(eval_curve(evals, out / "eval_curve.png", title))
    if hold_force is not None and trace.events["handover_s"] is not None:
        files.append(force_convergence(cfg, trace, hold_force, out / "force_convergence.png",
                                       ttl))
    return files, result


def _sb3_figures(run_dir: Path, start: tuple[float, float], trust_pickles: bool = False
                 ) -> tuple[list[Path], EvaluationResult]:
    """The figures of an SB3 run: the learning curve and the evaluation curve, and the test
    from ``start`` (force, x and y, path) where the evaluation keeps its trace (no guide
    table to draw)."""
    from forcerl_cli.evaluation.any_policy import evaluate_policy
    from forcerl_cli.io import storage
    from forcerl_cli.learners import sb3_files
    from forcerl_cli.runs.evaluations import read_evaluations

    cfg, info = sb3_files.load_sb3_run(run_dir, trust_pickles)
    model = sb3_files.load_model(run_dir, cfg, info)
    out = run_dir / FIGURES_DIR
    out.mkdir(exist_ok=True)
    title = f"{cfg.name} {cfg.learning.algorithm} s{cfg.seed}, {info.get('episodes_done', 0)} ep"
    result = evaluate_policy(cfg, model, observation=cfg.learning.observation,
                             starts=np.array([start]), name="greedy")
    files = []
    trace = (getattr(result, "traces", None) or {}).get(0)
    if trace is not None:
        ttl = f"{title}, greedy from q = ({start[0]:g}, {start[1]:g})"
        files += [contact_force(trace, out / "contact_force.png", ttl),
                  tool_xy_time(cfg, trace, out / "tool_xy_time.png", ttl),
                  tool_path(cfg, trace, out / "tool_path.png", ttl)]
    episodes = storage.read_episodes(run_dir)
    if len(episodes["episode"]):
        files.append(learning_curve(episodes, cfg, out / "learning_curve.png", title))
    evals = read_evaluations(run_dir)
    if len(evals["episode"]):
        files.append(eval_curve(evals, out / "eval_curve.png", title))
    return files, result
