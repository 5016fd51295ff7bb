"""Success against perturbation level, one panel per factor, and one panel of the fixed
combinations (``forcerl robustness``).  A seed group's line is the mean of its seeds; its
worst seed is marked beside it (a triangle, labelled with the seed number)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from forcerl_cli.io.storage import atomic_open

UNITS = {"angle_noise": "rad", "velocity_noise": "rad/s", "force_noise": "N", "delay": "ms",
         "wall_x_offset": "m", "wall_tilt": "deg", "force_angle_error": "deg",
         "angle_quantum": "rad", "velocity_quantum": "rad/s", "force_quantum": "N"}
COMBINATIONS = "combinations"
"""the panel of the fixed combinations (a suite's condition kind)"""


def _errorbar(ax: Any, x: list[Any], rows: list[dict[str, Any]], colour: str,
              label: str | None, **style: Any) -> None:
    """Mean success [%] of ``rows`` at ``x`` with its 95 % interval."""
    y = [100 * r["success_rate"] for r in rows]
    lo = [100 * (r["success_rate"] - r["ci95"][0]) for r in rows]
    hi = [100 * (r["ci95"][1] - r["success_rate"]) for r in rows]
    ax.errorbar(x, y, yerr=[lo, hi], marker="o", ms=3, capsize=2, color=colour, label=label,
                **style)


def _worst(ax: Any, x: list[Any], rows: list[dict[str, Any]], colour: str) -> None:
    """The worst seed of each condition: a triangle, its seed number beside it."""
    y = [100 * r["worst"]["success_rate"] for r in rows]
    ax.plot(x, y, ls="none", marker="v", ms=4, color=colour, alpha=0.8)
    for xi, yi, r in zip(x, y, rows, strict=True):
        ax.annotate(f"s{r['worst']['seed']}", (xi, yi), textcoords="offset points",
                    xytext=(2, -8), fontsize=5, color=colour)


def success_vs_level(summary: dict[str, Any], path: Path) -> Path:
    """One figure: a panel per factor, success [%] with 95 % intervals, a line per target
    (and its worst seed for a group); a panel of the combinations; the nominal and
    all-at-once results are drawn as horizontal marks in every panel."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = list(summary["factors"]) + ([COMBINATIONS] if summary.get("combinations") else [])
    ncol = min(4, len(panels))
    nrow = math.ceil(len(panels) / ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(3.4 * ncol, 2.7 * nrow), squeeze=False)
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for j, panel in enumerate(panels):
        ax = axes[j // ncol][j % ncol]
        for c, col in enumerate(summary["columns"]):
            colour = colours[c % len(colours)]
            if panel == COMBINATIONS:
                rows = [r for r in col["conditions"] if r["kind"] == "combination"]
                x: list[Any] = list(range(len(rows)))
            else:
                rows = [r for r in col["conditions"]
                        if r["kind"] == "factor" and r["factor"] == panel]
                x = [r["level"] for r in rows]
            _errorbar(ax, x, rows, colour, col["label"] if j == 0 else None,
                      ls="none" if panel == COMBINATIONS else "-")
            if col["seeds"] > 1:
                _worst(ax, x, rows, colour)
            every = [r for r in col["conditions"] if r["kind"] == "all"]
            if every:
                ax.axhline(100 * every[0]["success_rate"], color=colour, ls=":", lw=1)
        if panel == COMBINATIONS:
            names = list(summary["combinations"])
            ax.set_xticks(range(len(names)), names, rotation=30, ha="right", fontsize=6)
            ax.set_xlabel("fixed combination")
        else:
            unit = UNITS.get(panel, "x nominal" if panel.endswith("scale") else "")
            ax.set_xlabel(f"{panel} [{unit}]" if unit else panel)
        ax.set_ylim(-3, 103)
        if j % ncol == 0:
            ax.set_ylabel("greedy success [%]")
        if panel == "wall_stiffness_scale":
            ax.set_xscale("log")
    for j in range(len(panels), nrow * ncol):
        axes[j // ncol][j % ncol].set_visible(False)
    fig.legend(loc="upper center", ncol=len(summary["columns"]), frameon=False,
               bbox_to_anchor=(0.5, 1.0))
    fig.suptitle(f"suite {summary['suite']}: one factor at a time, fixed combinations "
                 "(dotted: all at once; triangles: a group's worst seed)",
                 y=0.005, va="bottom", fontsize=9)
    fig.tight_layout(rect=(0, 0.03, 1, 0.95))
    with atomic_open(Path(path), "wb") as fh:
        fig.savefig(fh, format="png", dpi=100)
    plt.close(fig)
    return Path(path)
