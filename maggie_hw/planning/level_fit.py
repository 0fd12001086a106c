"""The rates of a level from its readings: one fit over every stretch the robot lived.

A level (the battery) moves at a rate set by its *regime*: an action's own rate while it
runs (driving, dancing), else the first of the level's rules whose states hold (plugged:
charging), else its default rate. Over a *segment* — consecutive skills across which the
level's course is continuous and every regime known — each reading y_j, taken at t_j, is

    y_j = c + sum_g b_g T_g(t_j) + e_j

with T_g(t) the time spent in regime g since the segment began, c the level it began at and
e_j the reading's error. The rates b are fitted over all segments at once, each with its own
c (least squares within segments). Consecutive skills share their readings that way: a 10 s
idle between two skills at the player measures the standing drain through the level's
course across all three, not through the two noisy readings of its own.

What ends a segment: a record that does not follow the previous one (a canceled skill ran
between them), a change of the states the rules read that no regime explains, a depletion,
and the timed part of an action that runs ``until`` a level target (where it ends is not
seen: the charge's drive to the dock) — a new one starts once that end is surely past. A
segment is also cut every ``MAX_SEGMENT_S``, so that recent stretches can be told from old.

The bounds: a gauge clips (100 says "100 or more"), and a rising regime cannot take the
level past the top — a full battery on the charger stays full. The fit follows the level's
*clipped* course: from its start level it moves at the regimes' rates, is held at the top
while a rising regime would take it further, and leaves the top exactly where a falling
regime begins (from there on its course is known from the top itself). A reading is used
only where that course is predicted well inside the bounds: a few noise sds and half a
resolution step away (``BAND``) — chosen by the course, never by the reading's own noise,
so clipping does not bias what is kept — and not an outlier (``OUTLIER`` sds off the
course). The course and the readings used are iterated until they settle.

Honest intervals: the noise of a reading is measured from consecutive readings of a
segment (their difference cancels a course that is slightly off); each rate's 95 %
interval is that of the very rate reported — with the prior counted as ``strength``
segments' worth of information — from the spread of the segments' own scores (clustered
by segment: a drain that differs from run to run widens it), never narrower than the
readings' noise allows.
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from maggie_hw.decision.observation import Experience
from maggie_hw.loop.stats import t975
from maggie_hw.scenario.model import ActionSpec, Scenario
from maggie_hw.vocabulary import FAILED

MAX_SEGMENT_S = 1200.0          # robot-s: longer stretches are fitted as consecutive pieces
TIME_TOLERANCE_S = 1e-9
EXACT = 1e-7                    # a reading noise below this (x the level's span): an exact world
MIN_CLUSTERS = 5                # segments a regime needs before its interval is clustered

Regime = tuple                  # ("action", a) | ("rule", ri) | ("default",)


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


@dataclass(frozen=True)
class LevelFit:
    rates: dict[Regime, RateFit]
    noise: float | None                  # sd of a reading's error
    noise_ci: tuple[float, float] | None
    readings: int
    spreads: dict[Regime, float]         # coefficient of variation of an action's own rate, per run


class LevelTrack:
    """Sorts records into segments of one level (``add``) and fits its rates (``fit``)."""

    def __init__(self, prior: Scenario, level: int) -> None:
        self.prior = prior
        self.level = level
        lv = prior.levels[level]
        self.lo, self.hi = lv.minimum, lv.maximum
        self.resolution = lv.reading.resolution if lv.reading is not None else 0.0
        self.prior_noise = lv.reading.noise if lv.reading is not None else 0.0
        self.columns: dict[Regime, int] = {}
        self.prior_rate: list[float] = []
        self.closed: list[Segment] = []
        self._stack: tuple[int, _Rows] = (0, _rows([], 0))     # the closed segments' rows, stacked
        self._starts: list[float] = []                         # ... and where each began
        self.open: Segment | None = None
        self._states: tuple[int, ...] | None = None     # where the open segment's course is
        # regime -> (end, slope, its se, lowest and highest reading) of each run
        self._runs: dict[Regime, list[tuple[float, float, float, float, float]]] = {}
        self._rule_objects = set()
        for r in lv.rates:
            self._rule_objects |= {obj for obj, _ in r.when.terms}

    # -- regimes ------------------------------------------------------------------------
    def column(self, regime: Regime) -> int:
        col = self.columns.get(regime)
        if col is None:
            col = self.columns[regime] = len(self.prior_rate)
            self.prior_rate.append(self.prior_rate_of(regime))
        return col

    def prior_rate_of(self, regime: Regime) -> float:
        lv = self.prior.levels[self.level]
        if regime[0] == "action":
            return dict(self.prior.actions[regime[1]].level_rates)[self.level]
        if regime[0] == "rule":
            return lv.rates[regime[1]].rate_per_s
        return lv.default_rate_per_s

    def rule_regime(self, states: Sequence[int]) -> Regime:
        lv = self.prior.levels[self.level]
        ri = next((k for k, r in enumerate(lv.rates) if r.when.holds(states)), -1)
        return ("rule", ri) if ri >= 0 else ("default",)

    def _seen_states(self, states: Sequence[int]) -> tuple[int, ...]:
        return tuple(states[o] for o in sorted(self._rule_objects))

    # -- sorting one record ---------------------------------------------------------------
    def add(self, e: Experience, during: Sequence[int], timed_s: float | None) -> None:
        """File record ``e``; ``during`` is the states while it ran, ``timed_s`` an upper bound
        of its timed part if its action runs ``until`` this level (None otherwise)."""
        a = self.prior.actions[e.action]
        t0, t1 = e.before.time_s, e.after.time_s
        if e.depleted or t1 < t0 or not e.before.levels:
            self._close()
            return
        readings = sorted((t, y) for li, t, y in e.readings if li == self.level)
        if not readings:
            readings = [(t0, e.before.levels[self.level]), (t1, e.after.levels[self.level])]
        regime = self._regime(a, e, during)
        follows = (self.open is not None and e.follows and self._states == self._seen_states(e.before.states)
                   and t0 >= self._end() - 1e-6)
        if not follows:
            self._close()
        if self.open is None:
            # a new course starts at this skill: a reading taken before it began was taken
            # under a regime this record does not show
            readings = [r for r in readings if r[0] >= t0 - TIME_TOLERANCE_S]
            self.open = Segment(t0)
        else:
            self._interval(self._end(), t0, self.column(self.rule_regime(e.before.states)))
        if timed_s is not None:                         # its timed part's end is not seen
            self._take(readings, t0)
            self._close()
            resume = t0 + timed_s
            if t1 > resume:
                self.open = Segment(resume)
                self._interval(resume, t1, self.column(self.rule_regime(e.after.states)))
                self._take([r for r in readings if r[0] >= resume], t1)
        elif regime is None:                            # something no regime explains happened
            self._take(readings, t0)
            self._close()
        else:
            col = self.column(regime)
            self._interval(t0, t1, col)
            self._take(readings, t1)
            self._run_slope(regime, readings, t0, t1)
        self._states = self._seen_states(e.after.states)
        if self.open is not None and self.open.span() >= MAX_SEGMENT_S:
            self._cut()

    def _cut(self) -> None:
        """End the open segment and go on in a new one from its last reading (shared)."""
        old = self.open
        assert old is not None
        states = self._states
        self._close()
        if not old.t:
            return
        t_last, y_last = old.t[-1], old.y[-1]
        self.open = Segment(t_last, [(max(a, t_last), b, col) for a, b, col in old.intervals
                                     if b > t_last + TIME_TOLERANCE_S], [t_last], [y_last])
        self._states = states

    def _regime(self, a: ActionSpec, e: Experience, during: Sequence[int]) -> Regime | None:
        """The one regime of the level while ``e`` ran, or None if it changed unseen."""
        if any(li == self.level for li, _ in a.level_rates):
            return ("action", a.index)
        after = self.rule_regime(e.after.states)
        if self.rule_regime(during) == after:
            return after
        if e.status == FAILED and self.rule_regime(e.before.states) == after:
            return after                    # it failed by itself: none of its transitions
        return None

    def _end(self) -> float:
        seg = self.open
        assert seg is not None
        return seg.intervals[-1][1] if seg.intervals else seg.start

    def _interval(self, a: float, b: float, col: int) -> None:
        seg = self.open
        if seg is not None and b > a + TIME_TOLERANCE_S:
            seg.intervals.append((a, b, col))

    def _take(self, readings: Sequence[tuple[float, float]], until: float) -> None:
        seg = self.open
        if seg is None:
            return
        last = seg.t[-1] if seg.t else -math.inf
        for t, y in readings:
            if last + TIME_TOLERANCE_S < t <= until + TIME_TOLERANCE_S and t >= seg.start - TIME_TOLERANCE_S:
                seg.t.append(t)
                seg.y.append(y)
                last = t

    def _close(self) -> None:
        if self.open is not None and len(self.open.t) >= 2:
            self.closed.append(self.open)
            self._starts.append(self.open.start)
        self.open = None
        self._states = None

    def _run_slope(self, regime: Regime, readings: Sequence[tuple[float, float]], t0: float,
                   t1: float) -> None:
        """One run's own rate, from its readings inside it: how much runs differ, and
        whether the recent ones differ from the old (independent from run to run)."""
        inside = [(t, y) for t, y in readings if t0 - TIME_TOLERANCE_S <= t <= t1 + TIME_TOLERANCE_S
                  and self.lo < y < self.hi]
        if len(inside) < 5:
            return
        t = np.array([p[0] for p in inside])
        y = np.array([p[1] for p in inside])
        tc = t - t.mean()
        sxx = float(tc @ tc)
        if sxx <= 0:
            return
        slope = float(tc @ (y - y.mean())) / sxx
        resid = y - y.mean() - slope * tc
        se = math.sqrt(float(resid @ resid) / max(len(t) - 2, 1) / sxx)
        self._runs.setdefault(regime, []).append((t1, slope, se, float(y.min()), float(y.max())))

    def run_slopes(self, regime: Regime, since: float, until: float, band: float = 0.0) -> list[float]:
        """The own rates of the runs of ``regime`` that ended in [since, until), of those
        whose readings all lie ``band`` inside the bounds (near one, clipping biases a run's
        slope: only its readings on the near side survive)."""
        return [r[1] for r in self._runs.get(regime, [])
                if since <= r[0] < until and r[3] > self.lo + band and r[4] < self.hi - band]

    def band(self, noise: float | None) -> float:
        """How far inside the bounds a reading is safe from their clipping."""
        return BAND * (noise or 0.0) + self.resolution / 2

    # -- fitting ------------------------------------------------------------------------------
    def rows(self, since: float = -math.inf, until: float = math.inf) -> tuple[_Rows, np.ndarray] | None:
        """The rows of the segments that began in [since, until) and each one's first reading
        (None if there are none). The closed segments' rows are stacked once, as they close:
        every estimate fits a window of them, and a closed segment never changes."""
        columns = len(self.prior_rate)
        done, closed = self._stack
        if closed.design.shape[1] < columns:        # a regime met since: no time in it before
            missing = columns - closed.design.shape[1]
            closed = replace(closed, design=np.pad(closed.design, ((0, 0), (0, missing))))
        if done < len(self.closed):
            closed = _Rows.joined([closed, _rows(self.closed[done:], columns)])
        self._stack = (len(self.closed), closed)
        i = bisect.bisect_left(self._starts, since - 1e-6)
        j = bisect.bisect_left(self._starts, until)
        segs = self.closed[i:j]
        tail = self.open if (self.open is not None and len(self.open.t) >= 2
                             and since - 1e-6 <= self.open.start < until) else None
        if not segs and tail is None:
            return None
        lo = int(closed.first[i]) if i < closed.segments else len(closed.t)
        hi = int(closed.first[j]) if j < closed.segments else len(closed.t)
        parts = [_Rows(closed.t[lo:hi], closed.y[lo:hi], closed.design[lo:hi], closed.seg[lo:hi] - i,
                       closed.first[i:j] - lo, closed.reading[lo:hi])]
        if tail is not None:
            parts.append(_rows([tail], columns))
        rows = parts[0] if len(parts) == 1 else _Rows.joined(parts)
        return rows, np.array([s.y[0] for s in segs] + ([tail.y[0]] if tail is not None else []))

    def fit(self, strength: float, since: float = -math.inf, until: float = math.inf) -> LevelFit:
        """The rates from the segments that began in [since, until), the prior counted as
        ``strength`` segments' worth of information."""
        fitted = _fit(self.rows(since, until), self, strength)
        by_col = {col: regime for regime, col in self.columns.items()}
        rates: dict[Regime, RateFit] = {}
        if fitted is not None:
            for col, fit in fitted.rates.items():
                rates[by_col[col]] = fit
        spreads = {}
        band = self.band(None if fitted is None else fitted.noise)
        for regime, runs in self._runs.items():
            runs = [r for r in runs if since - 1e-6 <= r[0] < until
                    and r[3] > self.lo + band and r[4] < self.hi - band]
            if regime[0] == "action" and len(runs) >= 5 and regime in rates:
                slopes = np.array([r[1] for r in runs])
                tau2 = float(slopes.var(ddof=1)) - float(np.mean([r[2] ** 2 for r in runs]))
                mean = abs(rates[regime].value)
                spreads[regime] = math.sqrt(max(tau2, 0.0)) / mean if mean > 0 else 0.0
        return LevelFit(rates, None if fitted is None else fitted.noise,
                        None if fitted is None else fitted.noise_ci,
                        0 if fitted is None else fitted.n, spreads)


@dataclass
class _Rows:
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

    @staticmethod
    def joined(parts: Sequence[_Rows]) -> _Rows:
        """Rows of consecutive groups of segments, as one."""
        offsets = np.cumsum([0] + [len(p.t) for p in parts[:-1]])
        seg_offsets = np.cumsum([0] + [p.segments for p in parts[:-1]])
        return _Rows(np.concatenate([p.t for p in parts]), np.concatenate([p.y for p in parts]),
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


def _rows(segs: Sequence[Segment], columns: int) -> _Rows:
    if not segs:
        return _Rows(np.zeros(0), np.zeros(0), np.zeros((0, columns)), np.zeros(0, dtype=np.int64),
                     np.zeros(0, dtype=np.int64), np.zeros(0, dtype=bool))
    parts = [_segment_rows(seg, columns) for seg in segs]
    lengths = np.array([len(t) for t, _, _ in parts], dtype=np.int64)
    y = np.concatenate([y for _, y, _ in parts])
    return _Rows(np.concatenate([t for t, _, _ in parts]), y, np.concatenate([d for _, _, d in parts]),
                 np.repeat(np.arange(len(parts)), lengths), np.cumsum(lengths) - lengths, ~np.isnan(y))


@dataclass
class _Solved:
    rates: dict[int, RateFit]
    noise: float | None
    noise_ci: tuple[float, float] | None
    n: int


BAND = 3.0              # readings whose level is predicted this many noise sds from a bound: left out
OUTLIER = 5.0           # ... and those this many off the course
ROUNDS = 8


def _fit(stacked: tuple[_Rows, np.ndarray] | None, track: LevelTrack, strength: float) -> _Solved | None:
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
    b = np.asarray(track.prior_rate, dtype=float)
    c = first_y.astype(float)
    sigma = track.prior_noise
    y = rows.y
    reading = rows.reading
    censored = reading & ((y >= hi - 1e-9) | (y <= lo + 1e-9))
    used = np.zeros(len(y), dtype=bool)
    shown = np.zeros(0, dtype=np.int64)
    for _ in range(ROUNDS):
        course, anchor = _course(rows, b, c, hi)
        deff = rows.design - np.where(anchor[:, None] >= 0, rows.design[np.maximum(anchor, 0)], 0.0)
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
        shown = np.flatnonzero(info > 1e-12)
        if not len(shown) or len(z) < 2:
            return _Solved({}, None, None, 0)
        new_b = b.copy()
        new_b[shown] = _lstsq(x[:, shown].T @ x[:, shown], x[:, shown].T @ z)
        # each segment's start level: the mean of its free readings less their course
        in_seg = np.bincount(rows.seg[free], minlength=nseg)
        level = np.bincount(rows.seg[free], weights=y[free] - rows.design[free] @ new_b, minlength=nseg)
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
    deff = rows.design - np.where(anchor[:, None] >= 0, rows.design[np.maximum(anchor, 0)], 0.0)
    free, fixed = used & (anchor < 0), used & (anchor >= 0)
    x, z, group = _stack(deff, y, rows.seg, free, fixed, hi, nseg)
    xs = x[:, shown]
    a = xs.T @ xs
    # the prior, counted as `strength` segments' worth of each regime's information
    count = np.array([np.unique(group[np.abs(xs[:, k]) > 1e-12]).size for k in range(len(shown))])
    lam = np.diag(strength * np.diag(a) / np.maximum(count, 1))
    post = a + lam
    value = b.copy()
    value[shown] = _lstsq(post, xs.T @ z + lam @ b[shown])
    resid = z - xs @ value[shown]
    inv = np.linalg.pinv(post)
    n = len(z)
    dof = max(n - len(shown) - np.unique(rows.seg[free]).size, 1)
    model = inv * sigma ** 2
    clustered = _jackknife(xs, z, group, nseg, post, lam @ b[shown])
    rates: dict[int, RateFit] = {}
    for k, col in enumerate(shown):
        var = float(model[k, k])
        if count[k] >= MIN_CLUSTERS:
            var = max(var, float(clustered[k, k]))
        se = math.sqrt(max(var, 0.0))
        h = t975(max(int(count[k]) - 1, 1) if count[k] >= MIN_CLUSTERS else dof) * se
        v = float(value[col])
        rates[int(col)] = RateFit(v, float(measured[col]), se, (v - h, v + h), int(count[k]))
    noise_ci = _noise_interval(y - course, used, rows.seg, sigma)
    return _Solved(rates, sigma, noise_ci, int(used.sum()))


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


def _course(rows: _Rows, b: np.ndarray, c: np.ndarray, hi: float) -> tuple[np.ndarray, np.ndarray]:
    """The predicted level at every row, held at the top ``hi`` (the excess over it removed
    as it accumulates: a reflection), and for each row the row at which it last left the
    top (-1: not since its segment began)."""
    u = c[rows.seg] + rows.design @ b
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
    return course, anchor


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
