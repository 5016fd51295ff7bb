"""Confidence intervals for success rates and for means over training seeds.

Pure numpy-free arithmetic, so it is cheap to import and easy to check by hand.

==================  ===========================================================  =========
function            what                                                         reference
==================  ===========================================================  =========
wilson_interval     95 % interval of a binomial proportion k / n                 Wilson 1927
t_quantile          two-sided Student-t critical value t_{1 - (1-c)/2, df}       tables
mean_t_interval     mean of a sample and its t-interval (seeds are few)          -
first_reaching      first episode (or env step) where a curve reaches a level   -
interquartile_mean  mean of the middle 50 % (IQM), robust to outlier seeds      rliable
bootstrap_interval  95 % percentile bootstrap interval of a statistic           Efron 1979
==================  ===========================================================  =========

The last two follow rliable's practice (Agarwal et al. 2021, "Deep RL at the edge of the
statistical precipice"): over few seeds report the IQM with a bootstrap interval rather
than the mean alone.  The bootstrap draws from a ``numpy.random.Generator`` with a fixed
seed, so a table is reproducible.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

BOOTSTRAP_SEED = 20250401
BOOTSTRAP_SAMPLES = 2000

# t_{0.975, df} for df = 1 .. 30 (standard tables, 3 decimals).
_T975 = (12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228, 2.201, 2.179,
         2.160, 2.145, 2.131, 2.120, 2.110, 2.101, 2.093, 2.086, 2.080, 2.074, 2.069, 2.064,
         2.060, 2.056, 2.052, 2.048, 2.045, 2.042)
Z975 = 1.959963984540054


def wilson_interval(successes: int, n: int, z: float = Z975) -> tuple[float, float]:
    """Wilson score interval of the proportion ``successes / n`` (95 % for the default z).

    (p + z^2/2n -+ z sqrt(p (1 - p) / n + z^2 / 4n^2)) / (1 + z^2 / n), p = k / n.
    Unlike the normal (Wald) interval it stays inside [0, 1] and is not empty at k = 0.
    Returns (nan, nan) for n = 0.
    """
    if n <= 0:
        return math.nan, math.nan
    if not 0 <= successes <= n:
        raise ValueError(f"successes = {successes}: must be in [0, n = {n}]")
    p = successes / n
    z2 = z * z
    centre = p + z2 / (2 * n)
    half = z * math.sqrt(p * (1 - p) / n + z2 / (4 * n * n))
    denom = 1 + z2 / n
    # At k = 0 (k = n) the lower (upper) end is exactly 0 (1); rounding in centre - half
    # would leave ~1e-18 there, and a bound on the wrong side of p gives a negative error bar.
    lo = 0.0 if successes == 0 else min(p, max(0.0, (centre - half) / denom))
    hi = 1.0 if successes == n else max(p, min(1.0, (centre + half) / denom))
    return lo, hi


def t_quantile(df: int) -> float:
    """Two-sided 95 % Student-t critical value for ``df`` degrees of freedom (df >= 1).

    Table values up to df = 30, then the Cornish-Fisher expansion around the normal
    quantile (error < 1e-4 there).
    """
    if df < 1:
        raise ValueError(f"df = {df}: must be >= 1")
    if df <= len(_T975):
        return _T975[df - 1]
    z = Z975
    return (z + (z**3 + z) / (4 * df) + (5 * z**5 + 16 * z**3 + 3 * z) / (96 * df**2)
            + (3 * z**7 + 19 * z**5 + 17 * z**3 - 15 * z) / (384 * df**3))


def mean_t_interval(values: Sequence[float]) -> tuple[float, float, float]:
    """(mean, low, high): the sample mean with its 95 % Student-t interval.

    mean -+ t_{0.975, n-1} s / sqrt(n), s the sample standard deviation.  One value gives
    (value, nan, nan); none gives three nans.
    """
    n = len(values)
    if n == 0:
        return math.nan, math.nan, math.nan
    mean = sum(values) / n
    if n == 1:
        return mean, math.nan, math.nan
    s = math.sqrt(sum((v - mean) ** 2 for v in values) / (n - 1))
    half = t_quantile(n - 1) * s / math.sqrt(n)
    return mean, mean - half, mean + half


def first_reaching(x: Sequence[float], y: Sequence[float], level: float) -> float:
    """The first ``x`` whose ``y`` is >= ``level``; inf if the curve never reaches it.

    ``x`` are the evaluation points (episodes or env steps, increasing), ``y`` the greedy
    success rates there.  inf keeps a seed that never reached the level in the statistics:
    it sorts last, so the IQM stays finite while fewer than a quarter of the seeds miss.
    """
    for xi, yi in zip(x, y, strict=True):
        if yi >= level - 1e-12:
            return float(xi)
    return math.inf


def interquartile_means(rows: Any) -> Any:
    """``interquartile_mean`` of every row of a 2-D array, as an array: each row sorted,
    floor(n / 4) values dropped at each end, the rest summed left to right and divided."""
    import numpy as np

    n = rows.shape[1]
    k = n // 4
    mid = np.sort(rows, axis=1)[:, k:n - k]
    return np.cumsum(mid, axis=1)[:, -1] / mid.shape[1]


def interquartile_mean(values: Sequence[float]) -> float:
    """Mean of the middle 50 %: sort, drop floor(n / 4) values at each end, average the rest
    (``scipy.stats.trim_mean(values, 0.25)``, rliable's IQM).  Values may be inf."""
    import numpy as np

    if len(values) == 0:
        return math.nan
    return float(interquartile_means(np.asarray([values], dtype=np.float64))[0])


interquartile_mean.rows = interquartile_means  # type: ignore[attr-defined]
"""a statistic's ``rows``: the same statistic of every row at once (``bootstrap_interval``)"""


def bootstrap_interval(values: Sequence[float],
                       statistic: Callable[[Sequence[float]], float] = interquartile_mean,
                       samples: int = BOOTSTRAP_SAMPLES, seed: int = BOOTSTRAP_SEED,
                       confidence: float = 0.95) -> tuple[float, float]:
    """Percentile bootstrap interval of ``statistic`` over ``values`` (resampled with
    replacement ``samples`` times from a generator seeded by ``seed``).  inf values stay
    inf (a bound of inf: "not reached" lies in the interval).  Fewer than 2 values: nans."""
    import numpy as np

    n = len(values)
    if n < 2:
        return math.nan, math.nan
    rng = np.random.Generator(np.random.PCG64(seed))
    arr = np.asarray(values, dtype=np.float64)
    idx = rng.integers(0, n, size=(samples, n))
    rows = getattr(statistic, "rows", None)  # all resamples at once, where it can
    stats = np.sort(rows(arr[idx]) if rows is not None else
                    [statistic(list(arr[i])) for i in idx])
    lo_q, hi_q = (1 - confidence) / 2, 1 - (1 - confidence) / 2
    # the order statistics at the quantiles (no interpolation: inf stays inf)
    lo = stats[min(samples - 1, int(math.floor(lo_q * (samples - 1))))]
    hi = stats[min(samples - 1, int(math.ceil(hi_q * (samples - 1))))]
    return float(lo), float(hi)
