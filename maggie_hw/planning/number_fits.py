"""The estimate of one number from its samples, combined with the prior's, and whether it
changed: a mean, a time-weighted rate, an event's rate from interval-censored exposures;
each first measured on its last window alone against what came before (a part that wore),
and all of them together (the robot was moved). ``estimator.Estimator`` asks for every
number of the scenario; what it keeps of the changes found (where each number forgets from)
is the samples' own (``samples.Samples``), kept and restored with them.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from maggie_hw.loop.stats import t975
from maggie_hw.planning.estimates import (
    Change,
    Estimate,
    Summary,
    differs,
    fisher,
    map_rate,
    mean_se,
    ratio,
    separation,
)
from maggie_hw.planning.samples import Samples

CHANGE_POINTS = 12              # where in its window a change is looked for


class NumberFits:
    """How one number is estimated from its samples, and how a change of it is found: over
    ``samples``' settings (the prior's strength, the window, the test's z) and its record of
    the changes found."""

    def __init__(self, samples: Samples) -> None:
        self.samples = samples

    def window(self, key: str) -> float:
        """Where the number ``key`` forgets from: its last change, or the world's."""
        s = self.samples
        return max(s.since.get(key, -math.inf), s.world_since)

    def check_change(self, key: str, summarise: Summary, tested: Summary | None = None) -> None:
        """Compare the last window with what came before it (since the last change), as
        ``tested`` summarises them (``summarise`` by default); on a change, forget from the
        point in the window that ``summarise`` splits the two most clearly at."""
        s = self.samples
        if s.change_z <= 0:
            return
        cut = s.now - s.window_s
        since = self.window(key)
        if cut <= since:
            return
        test = tested or summarise
        recent, old = test(cut, math.inf), test(since, cut)
        if recent is None or old is None or not self.worth_reporting(recent, old):
            return
        if tested is not None:              # what it says of the change: the summary's own
            recent, old = summarise(cut, math.inf), summarise(since, cut)
            if recent is None or old is None:
                return
        best, best_gap = cut, separation(recent, old)
        for k in range(1, CHANGE_POINTS):                   # where in the window did it change?
            at = cut + s.window_s * k / CHANGE_POINTS
            after, before = summarise(at, math.inf), summarise(since, at)
            if after is not None and before is not None and after[2] >= 2:
                gap = separation(after, before)
                if gap > best_gap:
                    best, best_gap, recent, old = at, gap, after, before
        s.since[key] = best
        s.changes.append(Change(s.now, key, recent, old, best))

    def worth_reporting(self, recent: tuple[float, float, int], old: tuple[float, float, int]) -> bool:
        """Whether two estimates of a number (value, standard error, count) differ both
        solidly — as rarely as a normal deviate beyond ``change_z`` would, under the
        measurements' own noise — and by enough to matter: at least ``change_min`` of the
        larger of the two (a robot whose timing jitters measures an exact rate 1 % apart)."""
        s = self.samples
        big = abs(recent[0] - old[0]) >= s.change_min * max(abs(recent[0]), abs(old[0]))
        (value, se, n), (_, old_se, old_n) = recent, old
        if 0 < n < old_n and math.isfinite(old_se):
            # a short window's own spread is a poor measure of the noise (three lengths that
            # happen to agree): held to the spread the longer past showed, at its own count
            se = max(se, old_se * math.sqrt(old_n / n))
        return big and differs((value, se, n), old, s.change_z)

    def world_changed(self) -> bool:
        """Several numbers changed within one window (the robot was moved, not a part that
        wore): from the earliest of them on, every number forgets what came before — also the
        slow ones, a CD's mean seen to end a few times an hour, that no test could find soon."""
        s = self.samples
        if s.together <= 0:
            return False
        recent = [c for c in s.changes if c.key != "world" and c.time_s >= s.now - s.window_s
                  and c.since_s > s.world_since]
        if len({c.key for c in recent}) < s.together:
            return False
        s.world_since = min(c.since_s for c in recent)
        s.changes.append(Change(s.now, "world", (0.0, 0.0, 0), (0.0, 0.0, 0), s.world_since))
        return True

    def mean(self, key: str, unit: str, prior: float, samples: Sequence[tuple[float, float]],
              note: str = "", change: bool = True) -> Estimate:
        if change:
            def within(a: float, b: float) -> list[float]:
                return [x for t, x in samples if a <= t < b]
            self.check_change(key, lambda a, b: _summary(within(a, b)),
                              lambda a, b: _robust(within(a, b)))
        xs = [x for t, x in samples if t >= self.window(key)]
        n, n0 = len(xs), self.samples.n0
        if not n:
            return Estimate.kept(key, unit, prior, note=note)
        m = sum(xs) / n
        value = (n0 * prior + m * n) / (n0 + n)
        ci = None
        if n >= 2:
            sd = math.sqrt(sum((x - m) ** 2 for x in xs) / (n - 1))
            h = t975(n - 1) * sd / math.sqrt(n0 + n)
            ci = (value - h, value + h)
        return Estimate(key, unit, prior, value, measured=m, count=n, ci=ci, note=note)

    def growth_rate(self, key: str, prior_per_s: float,
                     pieces: Sequence[tuple[float, float, float]]) -> Estimate:
        """A rate from (time, change, duration) pieces, time-weighted; reported per minute.
        Its interval is the weighted mean's (each piece's rate weighted by its duration)."""
        def summary(a: float, b: float) -> tuple[float, float, int] | None:
            chosen = [(dx, dt) for t, dx, dt in pieces if a <= t < b]
            return ratio(chosen)[:3] if chosen else None
        self.check_change(key, summary)
        chosen = [(dx, dt) for t, dx, dt in pieces if t >= self.window(key)]
        if not chosen:
            return Estimate.kept(key, "/min", prior_per_s * 60)
        measured, se, n, total = ratio(chosen)
        pseudo = self.samples.n0 * total / n
        value = (pseudo * prior_per_s + measured * total) / (pseudo + total)
        ci = None
        if n >= 2:
            h = t975(n - 1) * se * total / (pseudo + total)
            ci = (60 * (value - h), 60 * (value + h))
        return Estimate(key, "/min", prior_per_s * 60, value * 60, measured=measured * 60, count=n, ci=ci)

    def event(self, key: str, prior_mean: float, hit: list[tuple[float, float]],
               exact: list[tuple[float, float]], miss: list[tuple[float, float]]) -> Estimate:
        """MAP of the rate of a memoryless event from its exposures: ended by it when it was
        seen (``exact``), ended by it somewhere between two decisions (``hit``,
        interval-censored), not ended by it (``miss``, censored)."""
        def summary(a: float, b: float) -> tuple[float, float, int] | None:
            h = sum(1 for t, _ in hit + exact if a <= t < b)
            exposure = sum(x for t, x in hit + exact + miss if a <= t < b)
            if exposure <= 0:
                return None
            return h / exposure, math.sqrt(max(h, 1)) / exposure, h
        self.check_change(key, summary)
        since = self.window(key)
        hits = [x for t, x in hit if t >= since]
        exacts = [x for t, x in exact if t >= since]
        misses = [x for t, x in miss if t >= since]
        n0 = self.samples.n0
        # Gamma(n0 + 1, n0 x prior mean): its mode is the prior's rate, as if n0 events had
        # been seen in n0 prior means of exposure
        shape, rate = n0 + 1.0, n0 * prior_mean
        lam = map_rate(hits, misses, shape, rate, exacts)
        value = 1.0 / lam
        measured = ci = None
        seen = len(hits) + len(exacts)
        if seen:
            measured = 1.0 / map_rate(hits, misses, 1.0, 0.0, exacts)
            info = fisher(hits, lam) + len(exacts) / lam ** 2 + (shape - 1) / lam ** 2
            if info > 0:
                se = 1.0 / (lam * math.sqrt(info))          # of log lambda, at the estimate
                ci = (value * math.exp(-1.96 * se), value * math.exp(1.96 * se))
        exposure = sum(hits) + sum(exacts) + sum(misses)
        timed = f", {len(exacts)} of them when they were seen" if exacts else ""
        return Estimate(key, "s", prior_mean, value, measured=measured,
                        count=len(hits) + len(exacts) + len(misses), ci=ci,
                        note=f"{seen} seen in {exposure:.0f} s of exposure{timed}")


def _summary(xs: Sequence[float]) -> tuple[float, float, int] | None:
    return mean_se(xs) if xs else None


def _robust(xs: Sequence[float]) -> tuple[float, float, int] | None:
    """A window's measurements as a change test compares them: their median and its standard
    error (1.2533 x 1.4826 x the median absolute deviation / sqrt n: the normal's, from a
    spread that a few long outliers do not make). A robot's skills last their time plus its
    own lag, now and then seconds more: the mean of a window with two such outliers is not
    the world changing."""
    if not xs:
        return None
    n = len(xs)
    median = _median(sorted(xs))
    if n < 2:
        return median, math.inf, n
    mad = _median(sorted(abs(x - median) for x in xs))
    return median, 1.2533 * 1.4826 * mad / math.sqrt(n), n


def _median(ordered: Sequence[float]) -> float:
    """The median of values in order (a window holds tens: no array is worth making)."""
    n = len(ordered)
    return float(ordered[n // 2]) if n % 2 else 0.5 * (ordered[n // 2 - 1] + ordered[n // 2])
