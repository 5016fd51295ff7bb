"""Success against perturbation level, one panel per factor (``forcerl robustness``)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from forcerl_cli.io.storage import atomic_open

UNITS = {"angle_noise": "rad", "velocity_noise": "rad/s", "force_noise": "N", "delay": "ms",
         "wall_x_offset": "m", "wall_tilt": "deg", "force_angle_error": "deg",
         "angle_quantum": "rad", "velocity_quantum": "rad/s", "force_quantum": "N"}


def success_vs_level(summary: dict[str, Any], path: Path) -> Path:
    """One figure: a panel per factor, success [%] with 95 % intervals, a line per target;
    the nominal and all-at-once results are drawn as horizontal marks in every panel."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    factors = list(summary["factors"])
    ncol = min(4, len(factors))
    nrow = math.ceil(len(factors) / ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(3.4 * ncol, 2.7 * nrow), squeeze=False)
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for j, factor in enumerate(factors):
        ax = axes[j // ncol][j % ncol]
        for c, col in enumerate(summary["columns"]):
            colour = colours[c % len(colours)]
            rows = [r for r in col["conditions"] if r["factor"] == factor]
            x = [r["level"] for r in rows]
            y = [100 * r["success_rate"] for r in rows]
            lo = [100 * (r["success_rate"] - r["ci95"][0]) for r in rows]
            hi = [100 * (r["ci95"][1] - r["success_rate"]) for r in rows]
            ax.errorbar(x, y, yerr=[lo, hi], marker="o", ms=3, capsize=2, color=colour,
                        label=col["label"] if j == 0 else None)
            every = [r for r in col["conditions"] if r["factor"] == "all"]
            if every:
                ax.axhline(100 * every[0]["success_rate"], color=colour, ls=":", lw=1)
        unit = UNITS.get(factor, "x nominal" if factor.endswith("scale") else "")
        ax.set_xlabel(f"{factor} [{unit}]" if unit else factor)
        ax.set_ylim(-3, 103)
        if j % ncol == 0:
            ax.set_ylabel("greedy success [%]")
        if factor == "wall_stiffness_scale":
            ax.set_xscale("log")
    for j in range(len(factors), nrow * ncol):
        axes[j // ncol][j % ncol].set_visible(False)
    fig.legend(loc="upper center", ncol=len(summary["columns"]), frameon=False,
               bbox_to_anchor=(0.5, 1.0))
    fig.suptitle(f"suite {summary['suite']}: one factor at a time (dotted: all at once)",
                 y=0.005, va="bottom", fontsize=9)
    fig.tight_layout(rect=(0, 0.03, 1, 0.95))
    with atomic_open(Path(path), "wb") as fh:
        fig.savefig(fh, format="png", dpi=100)
    plt.close(fig)
    return Path(path)
