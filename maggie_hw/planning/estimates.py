"""What the estimator gives and the statistics it combines measurements with: an estimate
of one number with its 95 % interval, a change found in one, and the means, standard errors,
tests of difference and the event rate's posterior it is built on.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from maggie_hw.loop.stats import normal_tail, t_tail
from maggie_hw.scenario.model import Scenario

MIN_CHANGE_SAMPLES = 5          # measurements each side before a noisy number is tested for change
# an estimate on [since, until): (value, standard error, count), or None where nothing shows it
Summary = Callable[[float, float], "tuple[float, float, int] | None"]


@dataclass(frozen=True)
class Estimate:
    """One number of the scenario as estimated: the prior's, the measurements' alone, the two
    combined (``value``) with its 95 % interval, and how many measurements there were."""

    key: str                         # the scenario file's key, e.g. drives.boredom.growth_per_minute
    unit: str
    prior: float
    value: float                     # the prior and the measurements combined
    measured: float | None = None    # from the measurements alone
    count: int = 0
    ci: tuple[float, float] | None = None   # 95 % interval of ``value``
    note: str = ""

    @classmethod
    def kept(cls, key: str, unit: str, prior: float, count: int = 0, note: str = "") -> Estimate:
        """The prior's number kept as it is: nothing measured (or nothing that tells it)."""
        return cls(key, unit, prior, prior, count=count, note=note)


@dataclass(frozen=True)
class Change:
    """A number found to have changed: when, which, the two estimates (value, standard
    error, count) of its last window and of what came before, and where it forgets from.
    ``key`` "world": several numbers changed at once, and every number forgets."""

    time_s: float
    key: str
    recent: tuple[float, float, int]
    old: tuple[float, float, int]
    since_s: float = -math.inf


@dataclass
class Estimates:
    """Every estimate of one fit, and the prior with them put in (or drawn from them)."""

    items: list[Estimate]
    scenario: Scenario               # the prior with every estimated number put in
    draw: Callable[[np.random.Generator], Scenario] | None = None   # ... or drawn from its interval

    def by_key(self) -> dict[str, Estimate]:
        return {e.key: e for e in self.items}

    def values(self) -> dict[str, float]:
        return {e.key: e.value for e in self.items}


def mean_se(xs: Sequence[float]) -> tuple[float, float, int]:
    """(mean, its standard error — inf for one value: unknown —, count)."""
    n = len(xs)
    m = sum(xs) / n
    if n < 2:
        return m, math.inf, n
    s = math.sqrt(sum((x - m) ** 2 for x in xs) / (n - 1))
    return m, s / math.sqrt(n), n


def separation(a: tuple[float, float, int], b: tuple[float, float, int]) -> float:
    """How clearly two estimates differ: their gap in standard errors (inf when exact)."""
    gap = abs(a[0] - b[0])
    se = math.hypot(a[1], b[1])
    if math.isinf(se):
        return 0.0
    return gap / se if se > 0 else (math.inf if gap > 1e-9 * max(1.0, abs(a[0])) else 0.0)


def differs(a: tuple[float, float, int], b: tuple[float, float, int], z: float) -> bool:
    """Whether two estimates (value, standard error, count) disagree as rarely as a normal
    deviate beyond ``z`` would: by Welch's t, so that a few noisy measurements are not
    taken for a change; exact ones (no error) by more than rounding."""
    (va, sa, na), (vb, sb, nb) = a, b
    gap = abs(va - vb)
    if gap <= 1e-9 * max(1.0, abs(va), abs(vb)) or math.isinf(sa) or math.isinf(sb):
        return False
    if sa == 0 and sb == 0:
        return True
    if min(na, nb) < MIN_CHANGE_SAMPLES:
        return False
    va2, vb2 = sa * sa, sb * sb
    df = (va2 + vb2) ** 2 / (va2 * va2 / (na - 1) + vb2 * vb2 / (nb - 1))
    return t_tail(gap / math.sqrt(va2 + vb2), df) < normal_tail(z)


def ratio(pieces: Sequence[tuple[float, float]]) -> tuple[float, float, int, float]:
    """(sum dx / sum dt, its standard error as a dt-weighted mean of the pieces' rates, n,
    sum dt)."""
    total = sum(dt for _, dt in pieces)
    mean = sum(dx for dx, _ in pieces) / total
    n = len(pieces)
    if n < 2:
        return mean, 0.0, n, total
    var = sum(dt * dt * (dx / dt - mean) ** 2 for dx, dt in pieces) * n / (n - 1)
    return mean, math.sqrt(var) / total, n, total


def score(hit: Sequence[float], miss_total: float, shape: float, rate: float,
          exact: int = 0) -> Callable[[float], float]:
    h = np.asarray(hit, dtype=float)

    def g(lam: float) -> float:
        """Derivative of the log posterior in lambda (decreasing)."""
        x = lam * h
        return float(np.sum(h * np.exp(-x) / -np.expm1(-x))) + exact / lam - miss_total \
            + (shape - 1) / lam - rate
    return g


def map_rate(hit: Sequence[float], miss: Sequence[float], shape: float, rate: float,
             exact: Sequence[float] = ()) -> float:
    """The posterior mode of an exponential rate, given exposures that ended in the event —
    bracketed by its skill (``hit``) or at a time seen (``exact``) — or not (``miss``), and a
    Gamma(shape, rate) prior."""
    miss_total = float(sum(miss)) + float(sum(exact))
    if not hit and not exact and shape <= 1:
        return 1.0 / max(miss_total, 1.0)            # never seen: not faster than once per exposure
    if not hit:                                      # every one timed: the closed form
        return (len(exact) + shape - 1) / max(miss_total + rate, 1e-9)
    g = score(hit, miss_total, shape, rate, len(exact))
    lo, hi = 1e-12, 1e3
    for _ in range(200):                               # bisection in log space
        mid = math.sqrt(lo * hi)
        if g(mid) > 0:
            lo = mid
        else:
            hi = mid
        if hi / lo < 1 + 1e-10:
            break
    return math.sqrt(lo * hi)


def fisher(hit: Sequence[float], lam: float) -> float:
    h = np.asarray(hit, dtype=float)
    x = lam * h
    return float(np.sum(h * h * np.exp(-x) / np.expm1(-x) ** 2))
