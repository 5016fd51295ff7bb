"""Episodes to threshold, IQM and bootstrap intervals on constructed cases with known
answers, and the study's aggregation of evaluations.csv over a seed group."""

import json
import math

import numpy as np
import pytest

from forcerl_cli.evaluation.stats import (
    bootstrap_interval,
    first_reaching,
    interquartile_mean,
)
from forcerl_cli.experiments.study import format_speed, group_curves, learning_speed
from forcerl_cli.runs.evaluations import append_evaluations


def test_first_reaching():
    x, y = [100, 200, 300, 400], [0.2, 0.55, 0.5, 0.96]
    assert first_reaching(x, y, 0.5) == 200  # the first crossing, not the last
    assert first_reaching(x, y, 0.95) == 400
    assert first_reaching(x, y, 0.99) == math.inf
    assert first_reaching(x, [0.95] * 4, 0.95) == 100  # reaching = at least the level


def test_interquartile_mean_is_scipys_trim_mean():
    # trim_mean(range(1, 11), 0.25) cuts 2 at each end: mean(3..8) = 5.5
    assert interquartile_mean(list(range(1, 11))) == 5.5
    assert interquartile_mean([1, 2, 3, 100]) == 2.5  # the outlier is trimmed
    assert interquartile_mean([4.0]) == 4.0
    assert interquartile_mean([1, 2, 3, 4, 5, 6, 7, math.inf]) == 4.5  # inf sorts last
    assert math.isnan(interquartile_mean([]))


def test_bootstrap_is_seeded_and_covers_the_statistic():
    v = [0.9, 0.95, 1.0, 0.85, 0.97, 0.92, 0.99, 0.88, 0.94, 0.96]
    lo, hi = bootstrap_interval(v)
    assert (lo, hi) == bootstrap_interval(v)  # same seed, same interval
    assert lo <= interquartile_mean(v) <= hi and min(v) <= lo and hi <= max(v)
    assert bootstrap_interval([5.0] * 6) == (5.0, 5.0)
    assert bootstrap_interval(v, seed=1) != (lo, hi)
    assert all(math.isnan(b) for b in bootstrap_interval([1.0]))


@pytest.mark.parametrize("n", [2, 5, 10, 17, 40])
def test_bootstrap_of_the_iqm_is_the_generic_bootstrap(n):
    """The IQM's all-resamples-at-once path gives the generic path's interval, bit for bit
    (inf included: episodes to a level that some seeds never reach)."""
    rng = np.random.default_rng(n)
    for v in (list(rng.random(n)), [math.inf, *rng.random(n - 1)], [math.inf] * n):
        assert bootstrap_interval(v) == bootstrap_interval(
            v, statistic=lambda x: interquartile_mean(x))


def _group(tmp_path, curves):
    """A seed group whose runs hold the given evaluations.csv curves."""
    group = tmp_path / "g"
    group.mkdir()
    (group / "group.json").write_text(json.dumps(
        {"experiment": "x", "seeds": list(range(len(curves))),
         "runs": [f"s{i}" for i in range(len(curves))]}))
    for i, rates in enumerate(curves):
        run = group / f"s{i}"
        run.mkdir()
        append_evaluations(run, [
            {"episode": 100 * (j + 1), "env_steps": 600 * (j + 1), "wall_seconds": j,
             "success_rate": r, "ci_low": 0, "ci_high": 1, "successes": round(20 * r),
             "n_starts": 20} for j, r in enumerate(rates)])
    return group


def test_learning_speed_known_answer(tmp_path):
    """Four seeds reach 50 % at 100, 200, 200, 300 episodes; 95 % at 300, 400, 500 and
    never.  Episodes to 50 %: mean 200, IQM (drop one at each end) 200; to 95 %: the IQM of
    (300, 400, 500, inf) is 450 and the mean is undefined; env steps are 6 per episode.
    In the row, never is None (strict JSON)."""
    curves = [[0.5, 0.8, 0.95, 1.0, 1.0],
              [0.3, 0.6, 0.9, 0.95, 1.0],
              [0.2, 0.5, 0.85, 0.9, 0.95],
              [0.1, 0.2, 0.5, 0.8, 0.9]]
    out = learning_speed(group_curves(_group(tmp_path, curves)), [1.0, 1.0, 0.95, 0.9])
    d50 = out["episodes_to_50"]
    assert d50["per_seed"] == [100, 200, 200, 300] and d50["reached"] == 4
    assert d50["mean"] == 200 and d50["iqm"] == 200
    lo, hi = d50["mean_ci95"]
    assert lo < 200 < hi
    d95 = out["episodes_to_95"]
    assert d95["per_seed"] == [300, 400, 500, None] and d95["reached"] == 3  # None: never
    assert d95["iqm"] == 450 and d95["mean"] is None
    assert out["env_steps_to_95"]["iqm"] == 6 * 450
    assert out["episodes_to_80"]["per_seed"] == [200, 300, 300, 400]
    assert out["success_iqm"] == pytest.approx(0.975)
    assert np.allclose(out["curve"]["success_mean"], np.mean(curves, axis=0))
    row = {"label": "x", **out}
    table = format_speed([row])
    assert "| x | 97.5% (" in table and "450" in table and "(3/4 seeds reached it)" in table
