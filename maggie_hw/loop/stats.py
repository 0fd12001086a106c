"""Mean and 95 % confidence half-width over independent runs (Student's t), a fraction's
interval (a bootstrap over the runs, within 0..1), and the tails and intervals the
estimator's tests need (scipy's incomplete beta function)."""

from __future__ import annotations

import math
from collections.abc import Sequence

from scipy.special import betainc, betaincinv

# Two-sided 95 % quantiles of Student's t, t_{0.975, df}, for df = 1..30.
_T975 = (12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228,
         2.201, 2.179, 2.160, 2.145, 2.131, 2.120, 2.110, 2.101, 2.093, 2.086,
         2.080, 2.074, 2.069, 2.064, 2.060, 2.056, 2.052, 2.048, 2.045, 2.042)
# Beyond df = 30: (df, quantile) anchors, interpolated in 1/df; 1.960 at infinity.
_T975_TAIL = ((40, 2.021), (60, 2.000), (120, 1.980))


def t975(df: int) -> float:
    if df < 1:
        return math.nan
    if df <= 30:
        return _T975[df - 1]
    anchors = ((30, _T975[-1]),) + _T975_TAIL + ((math.inf, 1.960),)
    for (d0, q0), (d1, q1) in zip(anchors, anchors[1:]):
        if df <= d1:
            x0, x1, x = 1 / d0, (0.0 if d1 == math.inf else 1 / d1), 1 / df
            return q0 + (q1 - q0) * (x0 - x) / (x0 - x1)
    return 1.960


def mean_ci95(values: Sequence[float]) -> tuple[float, float]:
    """(mean, half-width of the 95 % CI); the half-width is nan for fewer than two values."""
    n = len(values)
    mean = sum(values) / n
    if n < 2:
        return mean, math.nan
    var = sum((v - mean) ** 2 for v in values) / (n - 1)
    return mean, t975(n - 1) * math.sqrt(var / n)


BOOTSTRAP = 4000                # resamples of a fraction's interval (from a seed of its own)


def fraction_interval(values: Sequence[float]) -> tuple[float, float] | None:
    """The 95 % interval of the mean of fractions over independent runs, by a percentile
    bootstrap over them: always within what the runs showed, so within 0..1 (Student's t
    gave 79.4 ± 47.0 % on a few runs). Reproducible (its own seed); None for fewer than two."""
    import numpy as np

    n = len(values)
    if n < 2:
        return None
    x = np.asarray(values, dtype=float)
    rng = np.random.default_rng(20261218)
    means = x[rng.integers(0, n, size=(BOOTSTRAP, n))].mean(axis=1)
    lo, hi = np.quantile(means, [0.025, 0.975])
    return float(lo), float(hi)


def t_tail(t: float, df: float) -> float:
    """P(|T| > t) for Student's T with ``df`` degrees of freedom (any real df > 0)."""
    t = abs(t)
    if math.isinf(t):
        return 0.0
    return float(betainc(df / 2.0, 0.5, df / (df + t * t)))


def normal_tail(z: float) -> float:
    """P(|Z| > z) for a standard normal Z."""
    return math.erfc(abs(z) / math.sqrt(2.0))


def beta_interval(a: float, b: float) -> tuple[float, float]:
    """The central 95 % interval of a Beta(a, b) distribution (a >= 0, b > 0; a = 0 is the
    point mass at 0)."""
    if a <= 0:
        return 0.0, 0.0
    return float(betaincinv(a, b, 0.025)), float(betaincinv(a, b, 0.975))
