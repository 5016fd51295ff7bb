"""Confidence intervals against textbook values."""

import math

import pytest

from forcerl_cli.evaluation.stats import mean_t_interval, t_quantile, wilson_interval


def test_wilson_known_values():
    # Wilson 95 % for 8/10: (0.4902, 0.9433) (Newcombe 1998, table I style numbers)
    lo, hi = wilson_interval(8, 10)
    assert lo == pytest.approx(0.4902, abs=1e-4) and hi == pytest.approx(0.9433, abs=1e-4)
    lo, hi = wilson_interval(0, 200)
    assert lo == pytest.approx(0.0, abs=1e-12) and hi == pytest.approx(0.01884, abs=1e-4)
    lo, hi = wilson_interval(200, 200)
    assert hi == 1.0 and lo == pytest.approx(1 - 0.01884, abs=1e-4)
    assert all(math.isnan(v) for v in wilson_interval(0, 0))
    with pytest.raises(ValueError):
        wilson_interval(3, 2)


@pytest.mark.parametrize("n", [1, 3, 7, 10, 200, 500, 1000, 4096])
def test_wilson_ends_are_exact_and_bracket_the_rate(n):
    # k = 0 once gave lo = 1.7e-18 > p = 0: a negative error bar and a crash in robustness plots
    assert wilson_interval(0, n)[0] == 0.0
    assert wilson_interval(n, n)[1] == 1.0
    for k in range(0, n + 1, max(1, n // 50)):
        lo, hi = wilson_interval(k, n)
        assert 0.0 <= lo <= k / n <= hi <= 1.0


def test_t_quantiles_match_tables():
    assert t_quantile(1) == 12.706
    assert t_quantile(9) == 2.262
    assert t_quantile(40) == pytest.approx(2.0211, abs=2e-4)
    assert t_quantile(120) == pytest.approx(1.9799, abs=2e-4)
    with pytest.raises(ValueError):
        t_quantile(0)


def test_mean_t_interval():
    values = [0.8, 0.9, 0.85, 0.95, 0.75]
    mean, lo, hi = mean_t_interval(values)
    s = math.sqrt(sum((v - 0.85) ** 2 for v in values) / 4)
    assert mean == pytest.approx(0.85)
    assert hi - mean == pytest.approx(2.776 * s / math.sqrt(5))
    assert mean - lo == pytest.approx(hi - mean)
    m1, lo1, hi1 = mean_t_interval([0.5])
    assert m1 == 0.5 and math.isnan(lo1) and math.isnan(hi1)
