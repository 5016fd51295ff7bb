"""What a training session reports: ``RunSummary`` (the CLI prints it, ``--json`` as is)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True, slots=True, kw_only=True)
class RunSummary:
    """The end of one ``train_run`` call; ``greedy_*`` are the last greedy evaluation's
    (None when evaluation is off)."""

    greedy_success: float | None
    greedy_success_ci95: list[float] | None
    greedy_n_starts: int | None
    peak_rss_mib: float | None
    eval_seconds: float
    env_steps: int
    run_dir: str
    experiment: str
    algorithm: str
    status: str
    episodes_done: int
    seed: int
    train_seconds: float
    substeps: int
    ns_per_substep: float | None
    training_success_last_100: float | None
    final_filtered_reward: float | None

    @classmethod
    def of_greedy(cls, row: dict[str, Any] | None, **fields: Any) -> RunSummary:
        """A summary whose greedy keys come from an ``evaluations.csv`` row."""
        if row is None:
            return cls(greedy_success=None, greedy_success_ci95=None, greedy_n_starts=None,
                       **fields)
        return cls(greedy_success=row["success_rate"],
                   greedy_success_ci95=[row["ci_low"], row["ci_high"]],
                   greedy_n_starts=row["n_starts"], **fields)

    def to_json(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def peak_rss_mib() -> float | None:
    """Peak resident memory of this process so far [MiB] (None where not measurable)."""
    try:
        import resource
    except ImportError:
        return None
    import sys

    kib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return round(kib / (1024 * 1024 if sys.platform == "darwin" else 1024), 1)
