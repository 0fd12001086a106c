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
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from maggie_hw.decision.observation import Experience
from maggie_hw.planning.level_solve import BAND, RateFit, Rows, Segment, fit_rates, rows_of
from maggie_hw.scenario.model import ActionSpec, Scenario
from maggie_hw.vocabulary import FAILED

MAX_SEGMENT_S = 1200.0          # robot-s: longer stretches are fitted as consecutive pieces
TIME_TOLERANCE_S = 1e-9

Regime = tuple                  # ("action", a) | ("rule", ri) | ("default",)


def _regime(x: list[Any]) -> Regime:
    return (str(x[0]), *(int(v) for v in x[1:]))


def _segment_state(seg: Segment) -> dict[str, Any]:
    return {"start": seg.start, "intervals": [list(i) for i in seg.intervals], "t": list(seg.t),
            "y": list(seg.y)}


def _segment(x: dict[str, Any]) -> Segment:
    return Segment(float(x["start"]), [(float(a), float(b), int(c)) for a, b, c in x["intervals"]],
                   [float(v) for v in x["t"]], [float(v) for v in x["y"]])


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
        self._stack: tuple[int, Rows] = (0, rows_of([], 0))     # the closed segments' rows, stacked
        self._starts: list[float] = []                         # ... and where each began
        self.open: Segment | None = None
        self._states: tuple[int, ...] | None = None     # where the open segment's course is
        # regime -> (end, slope, its se, lowest and highest reading) of each run
        self._runs: dict[Regime, list[tuple[float, float, float, float, float]]] = {}
        self._rule_objects = set()
        for r in lv.rates:
            self._rule_objects |= {obj for obj, _ in r.when.terms}

    # -- what it holds, for a snapshot ----------------------------------------------------
    def state(self) -> dict[str, Any]:
        """What this track holds, JSON-ready (floats kept exactly): the regimes met, the
        segments closed and the one open, each run's own rate."""
        return {"columns": [[list(r), c] for r, c in self.columns.items()],
                "closed": [_segment_state(seg) for seg in self.closed],
                "open": None if self.open is None else _segment_state(self.open),
                "states": None if self._states is None else list(self._states),
                "runs": [[list(r), [list(x) for x in runs]] for r, runs in self._runs.items()]}

    def restore(self, state: dict[str, Any]) -> None:
        """Hold what ``state`` (of ``state()``) says, as if every record had been filed here."""
        self.columns, self.prior_rate = {}, []
        for regime, col in sorted(state["columns"], key=lambda rc: rc[1]):
            assert self.column(_regime(regime)) == col
        self.closed = [_segment(x) for x in state["closed"]]
        self._starts = [seg.start for seg in self.closed]
        self._stack = (0, rows_of([], 0))
        self.open = None if state["open"] is None else _segment(state["open"])
        self._states = None if state["states"] is None else tuple(int(x) for x in state["states"])
        self._runs = {_regime(r): [tuple(float(v) for v in x) for x in runs]   # type: ignore[misc]
                      for r, runs in state["runs"]}

    def forget_before(self, t: float) -> None:
        """Drop the segments that began, and the runs that ended, before ``t``: a long life's
        readings are not all kept (the fits look back ``readings_horizon_h``, the tests for
        change a window before that)."""
        k = bisect.bisect_left(self._starts, t)
        if k:
            del self.closed[:k]
            del self._starts[:k]
            done, stacked = self._stack
            self._stack = (done - k, stacked.of_segments(k, stacked.segments)) if done >= k \
                else (0, rows_of([], 0))
        for regime, runs in self._runs.items():
            if runs and runs[0][0] < t:
                self._runs[regime] = [r for r in runs if r[0] >= t]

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
    def rows(self, since: float = -math.inf, until: float = math.inf) -> tuple[Rows, np.ndarray] | None:
        """The rows of the segments that began in [since, until) and each one's first reading
        (None if there are none). The closed segments' rows are stacked once, as they close:
        every estimate fits a window of them, and a closed segment never changes."""
        columns = len(self.prior_rate)
        done, closed = self._stack
        if closed.design.shape[1] < columns:        # a regime met since: no time in it before
            missing = columns - closed.design.shape[1]
            closed = replace(closed, design=np.pad(closed.design, ((0, 0), (0, missing))))
        if done < len(self.closed):
            closed = Rows.joined([closed, rows_of(self.closed[done:], columns)])
        self._stack = (len(self.closed), closed)
        i = bisect.bisect_left(self._starts, since - 1e-6)
        j = bisect.bisect_left(self._starts, until)
        segs = self.closed[i:j]
        tail = self.open if (self.open is not None and len(self.open.t) >= 2
                             and since - 1e-6 <= self.open.start < until) else None
        if not segs and tail is None:
            return None
        parts = [closed.of_segments(i, j)]
        if tail is not None:
            parts.append(rows_of([tail], columns))
        rows = parts[0] if len(parts) == 1 else Rows.joined(parts)
        return rows, np.array([s.y[0] for s in segs] + ([tail.y[0]] if tail is not None else []))

    def fit(self, strength: float, since: float = -math.inf, until: float = math.inf) -> LevelFit:
        """The rates from the segments that began in [since, until), the prior counted as
        ``strength`` segments' worth of information."""
        fitted = fit_rates(self.rows(since, until), self, strength)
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
