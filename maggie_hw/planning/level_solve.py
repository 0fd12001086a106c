"""The least-squares fit under ``level_fit``: every stretch of a level's course (a
``Segment``) stacked into rows of readings and regime knots, and the rates solved by the
level's clipped course, robustly, with their intervals clustered by segment and the
reading noise from the residuals. ``level_fit.LevelTrack`` sorts the records into segments
and asks for the fit.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from maggie_hw.loop.stats import t975

EXACT = 1e-7                    # a reading noise below this (x the level's span): an exact world
MIN_CLUSTERS = 5                # segments a regime needs before its interval is clustered


@dataclass
class Segment:
    """One stretch of the level's course: its regime intervals and its readings."""

    start: float
    intervals: list[tuple[float, float, int]] = field(default_factory=list)   # (from, to, column)
    t: list[float] = field(default_factory=list)
    y: list[float] = field(default_factory=list)

    def span(self) -> float:
        return (self.intervals[-1][1] if self.intervals else self.start) - self.start


@dataclass(frozen=True)
class RateFit:
    """A regime's rate (per second) as fitted: with the prior, from the data alone, its
    95 % interval (of ``value``), its standard error, and how many segments showed it."""

    value: float
    measured: float | None
    se: float | None
    ci: tuple[float, float] | None
    count: int



@dataclass
class Rows:
    """Every segment's readings and regime changes ("knots"), stacked in time order."""

    t: np.ndarray
    y: np.ndarray                          # nan at a knot
    design: np.ndarray                     # (rows, columns): time in each regime since the start
    seg: np.ndarray                        # the segment of each row
    first: np.ndarray                      # the row each segment starts at
    reading: np.ndarray                    # a reading (not a knot)

    @property
    def segments(self) -> int:
        return len(self.first)

    def of_segments(self, i: int, j: int) -> Rows:
        """The rows of segments ``i`` to ``j`` (not ``j``), numbered from 0."""
        lo = int(self.first[i]) if i < self.segments else len(self.t)
        hi = int(self.first[j]) if j < self.segments else len(self.t)
        return Rows(self.t[lo:hi], self.y[lo:hi], self.design[lo:hi], self.seg[lo:hi] - i,
                    self.first[i:j] - lo, self.reading[lo:hi])

    @staticmethod
    def joined(parts: Sequence[Rows]) -> Rows:
        """Rows of consecutive groups of segments, as one."""
        offsets = np.cumsum([0] + [len(p.t) for p in parts[:-1]])
        seg_offsets = np.cumsum([0] + [p.segments for p in parts[:-1]])
        return Rows(np.concatenate([p.t for p in parts]), np.concatenate([p.y for p in parts]),
                     np.concatenate([p.design for p in parts]),
                     np.concatenate([p.seg + k for p, k in zip(parts, seg_offsets)]),
                     np.concatenate([p.first + o for p, o in zip(parts, offsets)]),
                     np.concatenate([p.reading for p in parts]))


def _design(seg: Segment, t: np.ndarray, columns: int) -> np.ndarray:
    """T_g(t): the time spent in each regime since the segment began, at each time ``t``."""
    out = np.zeros((len(t), columns))
    for a, b, col in seg.intervals:
        out[:, col] += np.clip(t, a, b) - a
    return out


def _segment_rows(seg: Segment, columns: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One segment's rows: its times, its readings (nan at a knot), its design."""
    knots = sorted({b for _, b, _ in seg.intervals} | {a for a, _, _ in seg.intervals})
    t = np.concatenate([np.asarray(seg.t, dtype=float), np.asarray(knots, dtype=float)])
    y = np.concatenate([np.asarray(seg.y, dtype=float), np.full(len(knots), np.nan)])
    order = np.argsort(t, kind="stable")
    t, y = t[order], y[order]
    return t, y, _design(seg, t, columns)


def rows_of(segs: Sequence[Segment], columns: int) -> Rows:
    if not segs:
        return Rows(np.zeros(0), np.zeros(0), np.zeros((0, columns)), np.zeros(0, dtype=np.int64),
                     np.zeros(0, dtype=np.int64), np.zeros(0, dtype=bool))
    parts = [_segment_rows(seg, columns) for seg in segs]
    lengths = np.array([len(t) for t, _, _ in parts], dtype=np.int64)
    y = np.concatenate([y for _, y, _ in parts])
    return Rows(np.concatenate([t for t, _, _ in parts]), y, np.concatenate([d for _, _, d in parts]),
                 np.repeat(np.arange(len(parts)), lengths), np.cumsum(lengths) - lengths, ~np.isnan(y))


@dataclass
class Solved:
    rates: dict[int, RateFit]
    noise: float | None
    noise_ci: tuple[float, float] | None
    n: int


BAND = 3.0              # readings whose level is predicted this many noise sds from a bound: left out
OUTLIER = 5.0           # ... and those this many off the course
ROUNDS = 8


class LevelBounds(Protocol):
    """What a fit needs of a level's track (``level_fit.LevelTrack``): its range, its
    reading's resolution and noise, and its rates as the scenario says them."""

    lo: float
    hi: float
    resolution: float
    prior_noise: float
    prior_rate: list[float]


def fit_rates(stacked: tuple[Rows, np.ndarray] | None, track: LevelBounds, strength: float) -> Solved | None:
    """The rates, by the level's clipped course: in each segment the level starts at its own
    c and moves by the regimes' rates, but it cannot pass the top — a rising regime holds it
    there, and it leaves the top exactly where a falling one begins (from then on its course
    is known from the top, no c needed). A reading is used only where the course is
    predicted well inside the bounds (``BAND`` noise sds, the resolution's half step): which
    readings are used depends on the course, never on their own noise, so the bounds'
    clipping does not bias the fit. Iterated until the course is stable."""
    ncol = len(track.prior_rate)
    if stacked is None or ncol == 0:
        return None
    rows, first_y = stacked
    lo, hi = track.lo, track.hi
    values = np.unique(rows.y[rows.reading])
    steps = np.diff(values)
    steps = steps[steps > 1e-9]
    # the readings' own step, where they show one (a gauge's 0.1 %), or the prior's
    resolution = max(track.resolution, float(steps.min()) if len(steps) >= 20 else 0.0)
    nseg = rows.segments
    # the rates, and last the readings' offset where their course runs from the top: a reading
    # there is the level encoded (0.01 % steps, truncated or rounded), not the level itself
    b = np.append(np.asarray(track.prior_rate, dtype=float), 0.0)
    c = first_y.astype(float)
    sigma = track.prior_noise
    y = rows.y
    reading = rows.reading
    censored = reading & ((y >= hi - 1e-9) | (y <= lo + 1e-9))
    used = np.zeros(len(y), dtype=bool)
    shown = np.zeros(0, dtype=np.int64)
    for _ in range(ROUNDS):
        course, anchor = _course(rows, b, c, hi)
        deff = _from_anchor(rows, anchor)
        if sigma > 0:                    # clipping would bias what is kept: keep away from it
            band = BAND * sigma + resolution / 2 + 1e-9
            take = reading & ~censored & (course < hi - band) & (course > lo + band)
        else:                            # exact: a reading at a bound is the level itself
            take = reading & (course <= hi + 1e-9) & (course >= lo - 1e-9)
        if sigma > 0 and used.any():
            take &= np.abs(y - course) <= OUTLIER * sigma + resolution
        free = take & (anchor < 0)
        fixed = take & (anchor >= 0)
        x, z, group = _stack(deff, y, rows.seg, free, fixed, hi, nseg)
        info = (x ** 2).sum(axis=0)
        info[ncol] *= np.abs(x[:, :ncol]).sum() > 0          # an offset only beside some rate
        shown = np.flatnonzero(info > 1e-12)
        if not len(shown) or len(z) < 2:
            return Solved({}, None, None, 0)
        new_b = b.copy()
        new_b[shown] = _lstsq(x[:, shown].T @ x[:, shown], x[:, shown].T @ z)
        # each segment's start level: the mean of its free readings less their course
        in_seg = np.bincount(rows.seg[free], minlength=nseg)
        level = np.bincount(rows.seg[free], weights=y[free] - rows.design[free] @ new_b[:ncol],
                            minlength=nseg)
        c = np.where(in_seg > 0, level / np.maximum(in_seg, 1), c)
        resid = y - _course(rows, new_b, c, hi)[0]
        new_sigma = _noise(resid, take, rows.seg)
        stable = np.array_equal(take, used) and np.allclose(new_b, b, rtol=1e-10, atol=1e-14)
        b, used = new_b, take
        sigma = new_sigma if new_sigma > EXACT * (hi - lo) else 0.0
        if stable:
            break
    measured = b.copy()
    course, anchor = _course(rows, b, c, hi)
    deff = _from_anchor(rows, anchor)
    free, fixed = used & (anchor < 0), used & (anchor >= 0)
    x, z, group = _stack(deff, y, rows.seg, free, fixed, hi, nseg)
    xs = x[:, shown]
    a = xs.T @ xs
    # the prior, counted as `strength` segments' worth of each regime's information
    count = np.array([np.unique(group[np.abs(xs[:, k]) > 1e-12]).size for k in range(len(shown))])
    lam = np.diag(np.where(shown < ncol, strength * np.diag(a) / np.maximum(count, 1), 0.0))
    post = a + lam
    value = b.copy()
    value[shown] = _lstsq(post, xs.T @ z + lam @ b[shown])
    resid = z - xs @ value[shown]
    inv = np.linalg.pinv(post)
    n = len(z)
    dof = max(n - len(shown) - np.unique(rows.seg[free]).size, 1)
    model = inv * sigma ** 2
    clustered = _jackknife(xs, z, group, nseg, post, lam @ b[shown])
    # a reading is the level encoded in steps of `resolution`; where nothing else moves it (no
    # noise beyond the steps' own) an encoded step comes late or early by up to one step
    # whichever way the level moves: over the time a segment spends in a regime, a rate is off
    # by up to a step over that time — for every segment alike. (With noise the steps fall
    # anywhere and are part of it.)
    systematic = resolution > 0 and sigma ** 2 <= resolution ** 2 / 12.0 * 1.5
    ends = np.append(rows.first[1:], len(rows.t)) - 1
    spent = rows.design[ends[np.unique(rows.seg[used])]] if used.any() else np.zeros((0, ncol))
    per_segment = spent.sum(axis=0) / np.maximum((spent > 1e-9).sum(axis=0), 1)
    rates: dict[int, RateFit] = {}
    for k, col in enumerate(shown):
        if col == ncol:
            continue                                  # the offset: no rate
        var = float(model[k, k])
        if count[k] >= MIN_CLUSTERS:
            var = max(var, float(clustered[k, k]))
        se = math.sqrt(max(var, 0.0))
        h = t975(max(int(count[k]) - 1, 1) if count[k] >= MIN_CLUSTERS else dof) * se
        if systematic and per_segment[col] > 0:
            h += resolution / per_segment[col]
        v = float(value[col])
        rates[int(col)] = RateFit(v, float(measured[col]), se, (v - h, v + h), int(count[k]))
    noise_ci = _noise_interval(y - course, used, rows.seg, sigma)
    # the reading's own noise is what the encoding's rounding does not explain (a step of q
    # adds q^2/12 of variance): an exact level read in 0.01 % steps has none
    rounding = resolution ** 2 / 12.0

    def beyond(x: float) -> float:
        return math.sqrt(max(x * x - rounding, 0.0))
    if noise_ci is not None:
        noise_ci = (beyond(noise_ci[0]), beyond(noise_ci[1]))
    return Solved(rates, beyond(sigma), noise_ci, int(used.sum()))


def _jackknife(x: np.ndarray, z: np.ndarray, group: np.ndarray, nseg: int, post: np.ndarray,
               prior_rhs: np.ndarray) -> np.ndarray:
    """The covariance of the rates by leaving out one segment at a time (the jackknife over
    segments): unlike the sandwich it is not fooled when a few long segments — one charge
    from empty — carry most of a rate's information, or when a drain that differs from run
    to run makes a segment's readings move together."""
    k = x.shape[1]
    present = np.unique(group)
    if len(present) < 2 or k == 0:
        return np.zeros((k, k))
    # each segment's share of the normal equations, one weighted count per entry
    parts = np.empty((nseg, k, k))
    for i in range(k):
        for j in range(i, k):
            parts[:, i, j] = parts[:, j, i] = np.bincount(group, weights=x[:, i] * x[:, j], minlength=nseg)
    rhs = np.stack([np.bincount(group, weights=x[:, i] * z, minlength=nseg) for i in range(k)], axis=1)
    total = x.T @ z + prior_rhs
    left = post[None, :, :] - parts[present]
    left += np.eye(k)[None] * 1e-12 * max(float(np.abs(post).max()), 1e-300)
    loo = np.linalg.solve(left, (total[None, :] - rhs[present])[:, :, None])[:, :, 0]
    dev = loo - loo.mean(axis=0)
    s = len(present)
    return (s - 1) / s * dev.T @ dev


def _from_anchor(rows: Rows, anchor: np.ndarray) -> np.ndarray:
    """The design from where each row's course last left the top (its own where it did not),
    and a column of ones for the rows that run from the top: the readings' offset there."""
    deff = rows.design - np.where(anchor[:, None] >= 0, rows.design[np.maximum(anchor, 0)], 0.0)
    return np.concatenate([deff, (anchor >= 0).astype(float)[:, None]], axis=1)


def _course(rows: Rows, b: np.ndarray, c: np.ndarray, hi: float) -> tuple[np.ndarray, np.ndarray]:
    """The predicted level at every row, held at the top ``hi`` (the excess over it removed
    as it accumulates: a reflection), and for each row the row at which it last left the
    top (-1: not since its segment began). ``b``: the rates, then the readings' offset on a
    course from the top, added to the rows that run from it."""
    u = c[rows.seg] + rows.design @ b[:-1]
    excess = u - hi
    # the running maximum of the excess within each segment: lift each segment above the last
    lift = np.zeros(rows.segments)
    span = np.abs(excess).max() + 1.0 if len(excess) else 1.0
    lift[:] = np.arange(rows.segments) * 4 * span
    lifted = excess + lift[rows.seg]
    running = np.maximum.accumulate(lifted) - lift[rows.seg]
    held = np.maximum(running, 0.0)
    course = u - held
    idx = np.arange(len(u))
    peak = np.where((lifted >= np.maximum.accumulate(lifted) - 1e-12) & (excess > -1e-12), idx, -1)
    last = np.maximum.accumulate(peak)
    anchor = np.where((held > 0) & (last >= rows.first[rows.seg]), last, -1)
    return course + np.where(anchor >= 0, b[-1], 0.0), anchor


def _stack(deff: np.ndarray, y: np.ndarray, seg: np.ndarray, free: np.ndarray, fixed: np.ndarray,
           hi: float, nseg: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The least-squares rows: readings with their segment's own start level less their
    segment's means (within), readings whose course runs from the top as they are."""
    xf, yf, gf = deff[free], y[free], seg[free]
    counts = np.bincount(gf, minlength=nseg).astype(float)
    counts = np.where(counts > 0, counts, 1.0)
    ym = np.bincount(gf, weights=yf, minlength=nseg) / counts
    xm = np.stack([np.bincount(gf, weights=xf[:, k], minlength=nseg) for k in range(deff.shape[1])],
                  axis=1) / counts[:, None] if deff.shape[1] else np.zeros((nseg, 0))
    x = np.concatenate([xf - xm[gf], deff[fixed]])
    z = np.concatenate([yf - ym[gf], y[fixed] - hi])
    return x, z, np.concatenate([gf, seg[fixed]])


def _noise(resid: np.ndarray, used: np.ndarray, seg: np.ndarray) -> float:
    """The readings' error, from consecutive used readings of a segment (their difference
    cancels a course that is slightly off); from the residuals themselves if too few."""
    idx = np.flatnonzero(used)
    if len(idx) < 2:
        return 0.0
    same = seg[idx[1:]] == seg[idx[:-1]]
    d = (resid[idx[1:]] - resid[idx[:-1]])[same]
    if len(d) < 10:
        d = resid[idx] * math.sqrt(2.0)
    mad = 1.4826 * float(np.median(np.abs(d - np.median(d))))
    d = d[np.abs(d) <= OUTLIER * mad + 1e-12]      # the outliers' part is left to the screening
    return float(np.sqrt(np.mean(d ** 2) / 2.0)) if len(d) else 0.0


def _noise_interval(resid: np.ndarray, used: np.ndarray, seg: np.ndarray,
                    sigma: float) -> tuple[float, float] | None:
    """95 % interval of ``sigma``: from the spread of the squared differences of
    non-overlapping pairs of consecutive readings (their kurtosis taken as it is: a
    reading's rounding is not normal)."""
    idx = np.flatnonzero(used)
    if sigma <= 0 or len(idx) < 8:
        return None
    same = np.flatnonzero(seg[idx[1:]] == seg[idx[:-1]])[::2]
    d2 = (resid[idx[same + 1]] - resid[idx[same]]) ** 2 / 2.0
    d2 = d2[d2 <= (OUTLIER * sigma) ** 2]
    if len(d2) < 4:
        return None
    rel = float(np.std(d2, ddof=1)) / max(float(np.mean(d2)), 1e-300) / math.sqrt(len(d2)) / 2.0
    return sigma * max(1.0 - 1.96 * rel, 0.0), sigma * (1.0 + 1.96 * rel)


def _lstsq(a: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    return np.linalg.lstsq(a, rhs, rcond=None)[0]
