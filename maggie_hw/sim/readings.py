"""What the gauges read of the levels: the levels' recent course as lived (the linear pieces,
kept as long as a reading or an action's readings may need them) and, for each gauged level,
its samples — the latest by a time, those within a run, and the first that will read at
least a target (what an ``until`` on the level waits for).

A level between two breakpoints moves on a line, clipped at its bounds; a sample's truth is
that line at the sample's time, and its reading the gauge's noise and resolution on it.
"""

from __future__ import annotations

import math

from maggie_hw.scenario.model import LevelSpec
from maggie_hw.sim.gauge import TIME_TOLERANCE_S, Gauge

INF = math.inf
MAX_SCAN = 1_000_000           # gauge periods looked ahead for an `until` before calling it stuck
KEPT_PIECES = 64               # pieces kept before the oldest no reading needs are dropped

Piece = tuple[float, tuple[float, ...], tuple[float, ...]]          # start, levels, rates
Line = tuple[int, float, float, float]                              # level, target, rate, x at t=0


def line(x: float, rate: float, dt: float, lo: float, hi: float) -> float:
    """A level ``dt`` after it was ``x``, moving at ``rate`` within [lo, hi]."""
    return min(max(x + rate * dt, lo), hi)


class LevelReadings:
    """The gauges of one world and the pieces of its levels' course they read."""

    def __init__(self, gauges: dict[int, Gauge]) -> None:
        self.gauges = gauges
        self.longest_period = max((g.period for g in gauges.values()), default=0.0)
        self._trace: list[Piece] = []
        self._keep_from = 0.0
        self._scan: tuple[Line, int, float | None] | None = None

    def keep_from_now(self, t: float) -> None:
        """An action begins at ``t``: its readings, and the last before it, must stay."""
        self._keep_from = t - 2.0 * self.longest_period

    def remember(self, t: float, levels: list[float], rates: list[float]) -> None:
        """A piece of the course begins at ``t``, the levels at ``levels``, moving at ``rates``."""
        trace = self._trace
        trace.append((t, tuple(levels), tuple(rates)))
        if len(trace) > KEPT_PIECES:             # keep what a reading or an action's readings need
            keep = min(self._keep_from, t - 2.0 * self.longest_period)
            drop = 0
            while drop < len(trace) - 1 and trace[drop + 1][0] <= keep:
                drop += 1
            del trace[:drop]

    def truth_at(self, level: int, t: float, specs: tuple[LevelSpec, ...], now: list[float]) -> float:
        """The true level at a recent time ``t`` (at most now), from the pieces kept."""
        lv = specs[level]
        for start, levels, rates in reversed(self._trace):
            if start <= t + TIME_TOLERANCE_S:
                return line(levels[level], rates[level], t - start, lv.minimum, lv.maximum)
        return now[level] if not self._trace else self._trace[0][1][level]

    def latest(self, level: int, t: float, specs: tuple[LevelSpec, ...],
               now: list[float]) -> tuple[int, float]:
        """(sample number, reading) of the last sample of ``level``'s gauge taken by ``t``."""
        g = self.gauges[level]
        k = g.latest(t)
        return k, g.reading(k, self.truth_at(level, g.time(k), specs, now))

    def between(self, a: float, b: float, specs: tuple[LevelSpec, ...],
                now: list[float]) -> list[tuple[int, float, float]]:
        """(level, time, reading) of every gauge sample in (a, b], and the last one taken by
        ``a``, in time order."""
        out = []
        for i, g in self.gauges.items():
            for k in [g.latest(a)] + g.between(a, b):
                tk = g.time(k)
                out.append((i, tk, g.reading(k, self.truth_at(i, tk, specs, now))))
        out.sort(key=lambda r: (r[1], r[0]))
        return out

    def first_at_least(self, level: int, target: float, rate: float, h: float, t: float, x: float,
                       lv: LevelSpec) -> float:
        """Time from ``t`` to the first gauge sample after it that reads at least ``target``,
        if within ``h`` (inf otherwise), the level at ``x`` then and moving at ``rate``.

        The samples scanned are remembered for the level's course (the line it moves on):
        the next piece of the same charge goes on from where this scan stopped."""
        g = self.gauges[level]
        course = (level, target, rate, x - rate * t)
        cached = self._scan
        k = -1
        if cached is not None and cached[0][:3] == course[:3] and abs(cached[0][3] - course[3]) <= 1e-9:
            k, found = cached[1], cached[2]
            if found is not None:
                if found > t + TIME_TOLERANCE_S:
                    return found - t
                k += 1                               # that sample is behind us
        return self._rescan(course, g, lv, h, t, x, k)

    def _rescan(self, course: Line, g: Gauge, lv: LevelSpec, h: float, t: float, x: float,
                k: int = -1) -> float:
        _, target, rate, _ = course
        lowest = g.lowest_truth_reading(target)
        if x >= lowest:
            start = t
        elif rate > 0 and lv.maximum >= lowest:
            start = t + (lowest - x) / rate          # before this no sample can read it
        else:
            return INF
        k = max(k, g.latest(t) + 1, g.latest(start) + 1)
        until = t + min(h, MAX_SCAN * g.period)
        k, found = g.first_reading_at_least(k, until, t, x, rate, target)
        if not found:
            self._scan = (course, k, None)           # nothing before k: go on from there
            return INF
        self._scan = (course, k, g.time(k))
        return g.time(k) - t
