"""Estimate a world's numbers from what the robot lived, starting from a prior.

The structure of the world is known (the scenario file); its numbers are what this module
measures, each from the skills the robot ran (object states, drives, levels and the time
before and after each, and the levels' readings while it ran):

======================  ====================================================  ==============
number                  measured from                                         combined
======================  ====================================================  ==============
action duration         each run's length (a run a depletion cut short not)   mean
... its spread          the same runs                                         coefficient of
                                                                              variation
... failure probability runs that failed with nothing explaining it (not a    Beta posterior
                        depletion, not its success condition)
level rates             every reading, through the level's course across      one fit
                        consecutive skills (``planning.level_fit``): robust,  (level_fit)
                        censored at the bounds, held at the top while full
... reading noise       that fit's residuals                                  MAD
... an action's rate    its runs' own slopes, less what their noise explains  between-run sd
    spread
drive growth            drive change / time where the drive grew freely       per time
drive saturation        a drive that stayed put above 0 over a skill          mean
satisfaction time       time from a satisfaction to the drive growing again   mean
event mean              how often the event's condition ended while it held:  MAP, Gamma
                        at the time the change was seen (exact), or where     prior
                        only the decision points bracket it (interval-
                        censored); the exposure runs on across records
charge-like actions     (``until`` a level) the total length less the time    mean
                        the level's rate gives for the rest: their timed part
======================  ====================================================  ==============

Each estimate combines the prior's number, counted as ``prior_strength`` observations, with
the measurements; its 95 % interval is the interval of that very estimate, so the estimate
always lies inside it (with the prior's weight, it is the posterior's under a normal model).
Numbers the decision points cannot show (the level's rate during a charge's drive to the
dock) keep the prior's value and say so.

**Change.** Every number is also measured on its last ``change_window_h`` alone; when that
disagrees with the older measurements both as rarely as a normal deviate beyond ``change_z``
would (Welch's t; ``number_fits.NumberFits.worth_reporting``) and by at least ``change_min``
of the larger of the two, the older ones are forgotten — from the point in the window that splits
the two most clearly (a part wore). When ``change_together`` numbers change within one
window, the world changed (the robot was moved): every number forgets what came before the
earliest of them. The planner replans as soon as an estimate leaves its interval.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from maggie_hw.decision.observation import Experience
from maggie_hw.loop.stats import beta_interval, t975
from maggie_hw.planning.estimates import Estimate, Estimates, Summary, mean_se
from maggie_hw.planning.level_fit import LevelFit, Regime
from maggie_hw.planning.number_fits import NumberFits
from maggie_hw.planning.numbers import Numbers
from maggie_hw.planning.samples import Samples
from maggie_hw.scenario.model import ActionSpec, Reading, Scenario, Variation

NOTICEABLE_NOISE = 1e-6         # x the level's span: a reading noise that is there at all
NOTICEABLE_SPREAD = 0.01        # a coefficient of variation worth planning with
EXACT_SPREAD = 1e-9             # ... and one that is only the rounding of equal lengths


class Estimator(Samples):
    """Fits ``prior``'s numbers to experience. ``add`` sorts each record into the samples of
    the numbers it shows (``samples.Samples``, which this is: once, so the cost of an estimate
    does not grow with a long life); ``estimates`` combines them with the prior, each number
    as ``number_fits`` estimates one. ``fit`` does both for a whole history."""

    def __init__(self, prior: Scenario, strength: float | None = None,
                 horizon_h: float | None = None, memory_h: float | None = None) -> None:
        super().__init__(prior, strength, horizon_h, memory_h)
        self.fits = NumberFits(self)

    def fit(self, experience: Sequence[Experience]) -> Estimates:
        fresh = Estimator(self.prior, self.n0, self.horizon_s / 3600.0, self.memory_s / 3600.0)
        for e in experience:
            fresh.add(e)
        return fresh.estimates()

    # -- combining them ---------------------------------------------------------------------
    def estimates(self) -> Estimates:
        got = self._estimates()
        return self._estimates() if self.fits.world_changed() else got

    def _estimates(self) -> Estimates:
        """Every number, in the order the scenario file has them: the levels' (their fits
        serve the actions' rates after them), the actions', the drives', the events'."""
        found = Found()
        fits = self._levels_into(found)
        self._action_rates_into(found, fits)
        self._actions_into(found, fits)
        self._drives_into(found)
        self._events_into(found)
        prior = self.prior
        return Estimates(found.items, found.numbers.scenario(prior),
                         lambda rng: found.drawn(rng).scenario(prior))

    def _levels_into(self, found: Found) -> dict[int, LevelFit]:
        """Each level's rates (its default and each rule's) and reading noise; its fit, by level."""
        fits: dict[int, LevelFit] = {}
        for li, lv in enumerate(self.prior.levels):
            fits[li] = fit = self._level(li)
            base = f"levels.{lv.name}"
            est = self._rate(f"{base}.rate_per_minute", lv.default_rate_per_s, fit, ("default",))
            found.put(est, "level_default", li, per=60.0)
            for ri, rule in enumerate(lv.rates):
                key = f"{base}.rates[{ri}].rate_per_minute"
                if ("rule", ri) not in fit.rates and self._slopes(li, ri):
                    est = self._from_slope(key, rule.rate_per_s, self._slopes(li, ri))
                else:
                    est = self._rate(key, rule.rate_per_s, fit, ("rule", ri))
                found.put(est, "level_rules", (li, ri), per=60.0)
            noise = self._noise(li, fit)
            found.items.append(noise)
            found.numbers.readings[li] = self._reading(li, noise)
        return fits

    def _action_rates_into(self, found: Found, fits: dict[int, LevelFit]) -> None:
        """Each action's own rates of the levels (a charge's kept: not seen apart)."""
        s = self.prior
        for a in s.actions:
            akey = f"objects.{s.objects[a.obj].name}.actions.{a.name}"
            for li, r in a.level_rates:
                key = f"{akey}.level_rates.{s.levels[li].name}"
                if a.until is not None:
                    found.items.append(Estimate.kept(
                        key, "%/min", r * 60, note="kept: its part of a charge is not seen apart at "
                                                   "decision points"))
                    continue
                est = self._rate(key, r, fits[li], ("action", a.index))
                found.put(est, "action_rates", (a.index, li), per=60.0)

    def _actions_into(self, found: Found, fits: dict[int, LevelFit]) -> None:
        """Each action's duration (a charge's timed part) and how its runs vary."""
        s, numbers = self.prior, found.numbers
        for a in s.actions:
            akey = f"objects.{s.objects[a.obj].name}.actions.{a.name}"
            if a.until is None:
                est = self.fits.mean(f"{akey}.duration_s", "s", a.duration_s,
                                     self._durations.get(a.index, []),
                                     "as the robot lived them, its own lag included")
            else:
                parts = self._timed_parts(a, self._until.get(a.index, []), numbers.level_rules,
                                          numbers.level_default)
                est = self.fits.mean(f"{akey}.duration_s", "s", a.duration_s, parts,
                                     "the timed part: total length less the rest at the level's rate")
                # its own drain is the prior's (not seen apart): the estimate may be off by what
                # that is off by, which no interval of these lengths can tell
                est = replace(est, ci=None)
            found.put(est, "durations", a.index)
            numbers.variation[a.index] = self._variation(a, akey, found.items, fits)

    def _drives_into(self, found: Found) -> None:
        """Each drive's saturation, growth and satisfaction time (a sensed drive's are its level's)."""
        s, numbers = self.prior, found.numbers
        for di, d in enumerate(s.drives):
            if d.sensed is not None:
                continue
            dkey = f"drives.{d.name}"
            sat = self.fits.mean(f"{dkey}.saturation", "", d.saturation, self._plateau.get(di, []))
            found.put(sat, "saturation", di)
            grow = [(t, dx, dt) for t, dx, dt, d1 in self._growth.get(di, []) if d1 < sat.value - 1e-6]
            est = self.fits.growth_rate(f"{dkey}.growth_per_minute", d.growth_per_s, grow)
            found.put(est, "growth", di, per=60.0)
            if d.satisfaction_s > 0 or any(di in a.satisfies for a in s.actions):
                g = numbers.growth[di]
                samples = [(t, elapsed - v / g) for t, elapsed, v in self._episodes.get(di, [])
                           if g > 0 and v / g < elapsed and v < sat.value - 1e-6]
                est = self.fits.mean(f"{dkey}.satisfaction_s", "s", d.satisfaction_s, samples)
                found.put(est, "satisfaction", di)

    def _events_into(self, found: Found) -> None:
        """Each event's mean time, from its exposures."""
        for ei, ev in enumerate(self.prior.events):
            est = self.fits.event(f"events[{ei}].mean_s", ev.mean_s, self._hits.get(ei, []),
                                  self._exact.get(ei, []), self._misses.get(ei, []))
            found.put(est, "event_means", ei)

    # -- levels -----------------------------------------------------------------------------
    def _level(self, li: int) -> LevelFit:
        """The level's fit since its last change (testing for a new one first: by the runs' own
        rates, independent from run to run, where there are two; in an exact world without
        them by the fit, whose rates are then exact)."""
        key = f"levels.{self.prior.levels[li].name}"
        track = self._tracks[li]
        fit = track.fit(self.n0, self._fit_from(key))
        if self.change_z <= 0 or self.now - self.window_s <= self.fits.window(key):
            return fit
        exact = not fit.noise
        windows: dict[tuple[float, float], LevelFit] = {}      # one fit of a window serves every regime

        def windowed(a: float, b: float) -> LevelFit:
            if (a, b) not in windows:
                windows[a, b] = track.fit(0.0, a, b)
            return windows[a, b]

        def summary(regime: Regime) -> Summary:
            def f(a: float, b: float) -> tuple[float, float, int] | None:
                slopes = track.run_slopes(regime, a, b, track.band(fit.noise))
                if not exact or len(slopes) >= 2:
                    # the runs' own rates, their spread the error: a robot's exact readings of
                    # runs whose timing jitters are no exact rate, and jitter is no change
                    return mean_se(slopes) if slopes else None
                got = windowed(a, b).rates.get(regime)
                return None if got is None or got.measured is None else (got.measured, 0.0, got.count)
            return f
        for regime in list(track.columns):
            before = self.fits.window(key)
            self.fits.check_change(key, summary(regime))
            if self.fits.window(key) != before:
                return track.fit(self.n0, self._fit_from(key))
        return fit

    def _fit_from(self, key: str) -> float:
        """Where a level's fit begins: its last change, or ``readings_horizon_h`` ago."""
        since = self.fits.window(key)
        return max(since, self.now - self.horizon_s) if self.horizon_s > 0 else since

    def _rate(self, key: str, prior_per_s: float, fit: LevelFit, regime: Regime) -> Estimate:
        f = fit.rates.get(regime)
        if f is None:
            return Estimate.kept(key, "%/min", prior_per_s * 60)
        ci = None if f.ci is None else (f.ci[0] * 60, f.ci[1] * 60)
        return Estimate(key, "%/min", prior_per_s * 60, f.value * 60,
                        measured=None if f.measured is None else f.measured * 60, count=f.count, ci=ci,
                        note=f"from {fit.readings} readings")

    def _noise(self, li: int, fit: LevelFit) -> Estimate:
        lv = self.prior.levels[li]
        prior = lv.reading.noise if lv.reading is not None else 0.0
        key = f"levels.{lv.name}.reading.noise"
        if fit.noise is None:
            return Estimate.kept(key, "", prior)
        return Estimate(key, "", prior, fit.noise, measured=fit.noise, count=fit.readings, ci=fit.noise_ci,
                        note="the readings' error about the fitted course")

    def _reading(self, li: int, noise: Estimate) -> Reading | None:
        """How the world reads level ``li``, as measured: the prior's gauge with the noise
        found, or one of the period seen, or (no noise at all) the level exactly."""
        lv = self.prior.levels[li]
        if noise.value <= NOTICEABLE_NOISE * (lv.maximum - lv.minimum):
            return None if lv.reading is None else replace(lv.reading, noise=0.0)
        if lv.reading is not None:
            return replace(lv.reading, noise=noise.value)
        gaps: Sequence[float] = self._gaps.get(li, ())
        period = float(np.median(gaps)) if gaps else Reading.period_s
        return Reading(noise=noise.value, resolution=0.0, period_s=max(period, 0.05))

    def _slopes(self, li: int, ri: int) -> list[tuple[float, float]]:
        out: list[tuple[float, float]] = []
        for ai, runs in self._until.items():
            until = self.prior.actions[ai].until
            assert until is not None
            if until.level == li:
                out.extend((gain, total) for _, r, gain, total in runs if r == ri)
        return out

    # -- actions ----------------------------------------------------------------------------
    def _variation(self, a: ActionSpec, akey: str, items: list[Estimate],
                   fits: dict[int, LevelFit]) -> Variation:
        """How the action's runs vary: the spread of its length, how often it fails by
        itself, how much its own rates differ from run to run."""
        v = a.variation
        key = f"{akey}.variation"
        spread = v.spread
        if a.until is None:
            xs = [x for t, x in self._durations.get(a.index, [])
                  if t >= self.fits.window(f"{akey}.duration_s")]
            if len(xs) >= 3:
                m, se, n = mean_se(xs)
                cv = se * math.sqrt(n) / m if m > 0 else 0.0
                cv = cv if cv > EXACT_SPREAD else 0.0       # lengths equal but for their rounding
                k = 1.96 / math.sqrt(2 * (n - 1))
                spread = cv
                items.append(Estimate(f"{key}.spread", "", v.spread, cv, measured=cv, count=n,
                                      ci=(cv * math.exp(-k), cv * math.exp(k)),
                                      note="the runs' coefficient of variation"))
        runs = self._runs.get(a.index, [])
        n = len(runs)
        fails = sum(1 for _, f in runs if f)
        p0, n0 = v.failure_probability, self.n0
        alpha, beta = n0 * p0 + fails, n0 * (1 - p0) + n - fails
        p = alpha / (alpha + beta) if alpha + beta > 0 else p0
        if n:
            # none seen: from 0 to where seeing none had a 2.5 % chance
            lo, hi = beta_interval(alpha, beta) if alpha > 0 else (0.0, 1.0 - 0.025 ** (1 / max(beta, 1e-9)))
            items.append(Estimate(f"{key}.failure_probability", "", p0, p, measured=fails / n, count=n,
                                  ci=(min(lo, p), max(hi, p)),
                                  note=f"{fails} of {n} runs failed by themselves"))
        rate_spread = v.rate_spread
        for li, _ in a.level_rates:
            between = fits[li].spreads.get(("action", a.index)) if li in fits else None
            if between is not None and a.until is None:
                rate_spread = between
                items.append(Estimate(f"{key}.rate_spread", "", v.rate_spread, between, measured=between,
                                      note="between runs, less what the readings' noise explains"))
        failing = [x for _, x in self._failing.get(a.index, [])]
        failure_s = sum(failing) / len(failing) if failing else v.failure_s
        return Variation(spread=spread if spread > NOTICEABLE_SPREAD else 0.0, law=v.law,
                         failure_probability=p if p > 0 else 0.0,
                         rate_spread=rate_spread if rate_spread > NOTICEABLE_SPREAD else 0.0,
                         failure_s=failure_s)

    # -- numbers from runs' slopes and timed parts --------------------------------------------
    def _from_slope(self, key: str, prior: float, runs: list[tuple[float, float]]) -> Estimate:
        x = np.array([g for g, _ in runs])
        y = np.array([t for _, t in runs])
        if len(runs) < 3 or np.ptp(x) < 1e-3 * max(abs(x).max(), 1.0):
            return Estimate.kept(key, "%/min", prior * 60, note="not yet: needs charges from several levels")
        slope, intercept = (float(v) for v in np.polyfit(x, y, 1))
        if slope <= 0:
            return Estimate.kept(key, "%/min", prior * 60, count=len(runs),
                                 note="kept: the charges' lengths do not grow with what they charge")
        measured = 1.0 / slope
        n = len(runs)
        value = (self.n0 * prior + n * measured) / (self.n0 + n)
        resid = y - (slope * x + intercept)
        se = math.sqrt(float(resid @ resid) / max(n - 2, 1) / float(((x - x.mean()) ** 2).sum()))
        h = t975(max(n - 2, 1)) * se
        # the interval of the slope, turned into rates, moved to centre on the value reported
        ci = (60.0 / (slope + h), 60.0 / (slope - h)) if slope > h else None
        if ci is not None:
            shift = value * 60 - measured * 60
            ci = (ci[0] + shift, ci[1] + shift)
        return Estimate(key, "%/min", prior * 60, value * 60, measured=measured * 60, count=n, ci=ci,
                        note="from how long charges take against what they charge")

    @staticmethod
    def _timed_parts(a: ActionSpec, runs: Sequence[tuple[float, int, float, float]],
                     rules: dict[tuple[int, int], float],
                     defaults: dict[int, float]) -> list[tuple[float, float]]:
        """For an action that runs until a level target, its timed part from each success:
        total length = d + (target - start - r_a d) / r_rest, r_a the action's own rate."""
        assert a.until is not None
        li = a.until.level
        r_a = dict(a.level_rates).get(li, 0.0)
        out = []
        for t, ri, gain, total in runs:
            r_rest = rules[(li, ri)] if ri >= 0 else defaults[li]
            if r_rest > 0 and abs(1 - r_a / r_rest) > 1e-9:
                out.append((t, (total - gain / r_rest) / (1 - r_a / r_rest)))
        return out



@dataclass
class Found:
    """The estimates of one fit as they are made: each in ``items``, its value put where it
    goes in ``numbers`` (scaled to the scenario's unit), and remembered there for ``drawn``."""

    items: list[Estimate] = field(default_factory=list)
    numbers: Numbers = field(default_factory=Numbers)
    placed: list[tuple[Estimate, str, Any, float]] = field(default_factory=list)

    def put(self, est: Estimate, table: str, key: Any, per: float = 1.0) -> None:
        """``est`` found: its value goes to ``numbers``' ``table`` at ``key``, ``per`` of its
        unit to the scenario's (60: a rate per minute, per second in the scenario)."""
        self.items.append(est)
        getattr(self.numbers, table)[key] = est.value / per
        self.placed.append((est, table, key, 1 / per))

    def drawn(self, rng: np.random.Generator) -> Numbers:
        """The numbers drawn from their intervals (normal, sd a quarter of the interval's
        width, of the same sign); those without one, and the variation, as estimated."""
        copy = self.numbers.copy()
        for est, table, key, scale in self.placed:
            if est.ci is None:
                continue
            sd = (est.ci[1] - est.ci[0]) / (2 * 1.96)
            x = float(rng.normal(est.value, sd)) if sd > 0 else est.value
            getattr(copy, table)[key] = (x if x * est.value > 0 else est.value * 1e-3) * scale
        return copy
