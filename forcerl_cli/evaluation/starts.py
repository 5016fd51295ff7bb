"""The starts of the test simulation (``docs/model.md``, section "Evaluation protocol"): the
thesis's start, a start given on the command line, and the check that a start is outside
the wall.  The random starts and each start's generator: ``sim.compiled.evaluation_starts``
and ``start_rng``.
"""

from __future__ import annotations

from forcerl_cli.config import ExperimentConfig
from forcerl_cli.errors import EvaluationError
from forcerl_cli.sim.simulation import inside_wall

THESIS_START = (1.0, 1.0)
"""the start of the thesis's test simulation, q = (1, 1) rad"""


def check_start(cfg: ExperimentConfig, q: tuple[float, float]) -> None:
    """Refuse a start that puts the tool inside the wall (``sim.simulation.inside_wall``)."""
    reason = inside_wall(cfg, float(q[0]), float(q[1]))
    if reason:
        raise EvaluationError(reason)


def parse_start(text: str) -> tuple[float, float]:
    """``'1,1'`` -> (1.0, 1.0) [rad]."""
    parts = text.replace(" ", "").split(",")
    try:
        q1, q2 = (float(v) for v in parts)
    except ValueError:
        raise EvaluationError(f"start {text!r}: must be two angles Q1,Q2 in rad, "
                              "e.g. 1,1") from None
    return q1, q2
