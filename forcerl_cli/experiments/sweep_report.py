"""``forcerl sweep show`` and ``forcerl sweep best``: what a sweep found.

``show`` tabulates the best complete trials (objective value, mean greedy success, episodes,
episodes to 95 %, every searched value, the trial's seed-group folder), the trial states,
the parameter importances (Optuna's PED-ANOVA) and saves the optimisation history and the
importances as PNGs.  ``best_experiment`` rebuilds the best trial's experiment from the base
experiment stored in the study, as a file ``forcerl train`` takes.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml

from forcerl_cli.config import ExperimentConfig, apply_overrides
from forcerl_cli.errors import ConfigError
from forcerl_cli.experiments.sweep import ATTR, finished, state_counts


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def best_table(study: Any, top: int = 10) -> str:
    trials = finished(study)[:top]
    keys = sorted({k for t in trials for k in t.params})
    head = ["trial", "value", "success", "episodes", "95 % at", *keys, "folder"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for t in trials:
        u = t.user_attrs
        row = [str(t.number), f"{t.value:.5f}", f"{u.get('mean_success', float('nan')):.1%}",
               str(u.get("episodes_done", "-")), str(u.get("episodes_to_95") or "-"),
               *[_fmt(t.params.get(k, "-")) for k in keys], str(u.get("folder", "-"))]
        lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines)


IMPORTANCE = "PED-ANOVA"
"""the importance measure: Optuna's PedAnovaImportanceEvaluator, named explicitly so that it
does not change with Optuna's default (fANOVA, the alternative, needs scikit-learn)"""


def _evaluator() -> Any:
    from optuna.importance import PedAnovaImportanceEvaluator

    return PedAnovaImportanceEvaluator()


def importances(study: Any) -> dict[str, float]:
    """PED-ANOVA importances of the searched keys over complete trials ({} with too few)."""
    import warnings

    import optuna

    if len(finished(study)) < 3:
        return {}
    try:
        with warnings.catch_warnings():  # e.g. "quantiles select the same set of trials"
            warnings.simplefilter("ignore")
            return dict(optuna.importance.get_param_importances(study,
                                                                evaluator=_evaluator()))
    except (RuntimeError, ValueError, ZeroDivisionError):
        return {}


def save_figures(study: Any, folder: Path) -> list[Path]:
    """optimisation_history.png and param_importances.png in ``folder``."""
    import warnings

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from optuna.visualization import matplotlib as ovm

    folder.mkdir(parents=True, exist_ok=True)
    out = []
    plots = [("optimisation_history.png", ovm.plot_optimization_history)]
    if importances(study):
        plots.append(("param_importances.png",
                      lambda st: ovm.plot_param_importances(st, evaluator=_evaluator())))
    for name, plot in plots:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            ax = plot(study)
        fig = ax.figure if hasattr(ax, "figure") else ax[0].figure
        fig.set_size_inches(8, 5)
        fig.tight_layout()
        path = folder / name
        fig.savefig(path, dpi=110)
        plt.close(fig)
        out.append(path)
    return out


def summary(study: Any, top: int = 10) -> dict[str, Any]:
    trials = finished(study)
    return {"study": study.study_name, "states": state_counts(study),
            "best": [{"number": t.number, "value": t.value, "params": t.params,
                      **t.user_attrs} for t in trials[:top]],
            "importances": importances(study)}


def best_experiment(study: Any, name: str | None = None, trial: Any = None
                    ) -> tuple[ExperimentConfig, Any]:
    """The best complete trial's experiment (the base experiment with its values), or
    that of ``trial``."""
    trials = finished(study)
    if not trials:
        raise ConfigError(f"study {study.study_name!r} has no complete trial yet")
    best = trial if trial is not None else trials[0]
    ident = study.user_attrs.get(ATTR)
    if not ident:
        raise ConfigError(f"study {study.study_name!r} was not made by forcerl sweep")
    import json

    overrides = [f"{k}={json.dumps(v)}" for k, v in best.params.items()]
    raw = apply_overrides(ident["base"], overrides)
    raw["name"] = name or (f"{study.study_name}-best" if trial is None
                           else f"{study.study_name}-trial{best.number}")
    raw["seed"] = 0
    return ExperimentConfig.from_mapping(raw, source=f"study {study.study_name}"), best


def best_yaml(study: Any, cfg: ExperimentConfig, trial: Any) -> str:
    u = trial.user_attrs
    head = [f"# best trial {trial.number} of sweep {study.study_name!r}: objective "
            f"{trial.value:.5f}, mean greedy success {u.get('mean_success', 0):.1%} over "
            f"seeds {study.user_attrs[ATTR]['seeds']}",
            f"# episodes to 95 %: {u.get('episodes_to_95') or 'not reached'}; trial folder "
            f"{u.get('folder')}",
            "# searched: " + ", ".join(f"{k}={_fmt(v)}" for k, v in trial.params.items())]
    return "\n".join(head) + "\n" + yaml.safe_dump(cfg.to_mapping(), sort_keys=False)
