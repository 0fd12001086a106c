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
disagrees with the older measurements as rarely as a normal deviate beyond ``change_z``
would (Welch's t), the older ones are forgotten — from the point in the window that splits
the two most clearly (a part wore). When ``change_together`` numbers change within one
window, the world changed (the robot was moved): every number forgets what came before the
earliest of them. The planner replans as soon as an estimate leaves its interval.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import replace
from typing import Any

import numpy as np

from maggie_hw.decision.observation import Experience
from maggie_hw.loop.stats import beta_interval, t975
from maggie_hw.planning.estimates import Estimate, Estimates, Summary, mean_se
from maggie_hw.planning.level_fit import LevelFit, Regime
from maggie_hw.planning.number_estimates import NumberEstimates
from maggie_hw.planning.samples import EPS
from maggie_hw.scenario.model import ActionSpec, Reading, Scenario, Variation

NOTICEABLE_NOISE = 1e-6         # x the level's span: a reading noise that is there at all
NOTICEABLE_SPREAD = 0.01        # a coefficient of variation worth planning with
EXACT_SPREAD = 1e-9             # ... and one that is only the rounding of equal lengths


class Estimator(NumberEstimates):
    """Fits ``prior``'s numbers to experience. ``add`` sorts each record into the samples of
    the numbers it shows (``samples.Samples``: once, so the cost of an estimate does not grow
    with a long life); ``estimates`` combines them with the prior, each number as
    ``number_estimates`` estimates one. ``fit`` does both for a whole history."""

    def fit(self, experience: Sequence[Experience]) -> Estimates:
        fresh = Estimator(self.prior, self.n0, self.horizon_s / 3600.0, self.memory_s / 3600.0)
        for e in experience:
            fresh.add(e)
        return fresh.estimates()

    # -- combining them ---------------------------------------------------------------------
    def estimates(self) -> Estimates:
        got = self._estimates()
        return self._estimates() if self._world_changed() else got

    def _estimates(self) -> Estimates:
        s = self.prior
        items: list[Estimate] = []
        durations: dict[int, float] = {}
        variation: dict[int, Variation] = {}
        action_rates: dict[tuple[int, int], float] = {}
        level_default: dict[int, float] = {}
        level_rules: dict[tuple[int, int], float] = {}
        readings: dict[int, Reading | None] = {}
        growth: dict[int, float] = {}
        saturation: dict[int, float] = {}
        satisfaction: dict[int, float] = {}
        event_means: dict[int, float] = {}
        fits: dict[int, LevelFit] = {}
        placed: list[tuple[Estimate, dict[Any, Any], Any, float]] = []    # each number, where it goes
        for li, lv in enumerate(s.levels):
            fits[li] = fit = self._level(li)
            base = f"levels.{lv.name}"
            est = self._rate(f"{base}.rate_per_minute", lv.default_rate_per_s, fit, ("default",))
            items.append(est)
            level_default[li] = est.value / 60.0
            placed.append((est, level_default, li, 1 / 60.0))
            for ri, rule in enumerate(lv.rates):
                key = f"{base}.rates[{ri}].rate_per_minute"
                if ("rule", ri) not in fit.rates and self._slopes(li, ri):
                    est = self._from_slope(key, rule.rate_per_s, self._slopes(li, ri))
                else:
                    est = self._rate(key, rule.rate_per_s, fit, ("rule", ri))
                items.append(est)
                level_rules[(li, ri)] = est.value / 60.0
                placed.append((est, level_rules, (li, ri), 1 / 60.0))
            items.append(self._noise(li, fit))
            readings[li] = self._reading(li, items[-1])
        for a in s.actions:
            akey = f"objects.{s.objects[a.obj].name}.actions.{a.name}"
            for li, r in a.level_rates:
                if a.until is not None:
                    items.append(Estimate(f"{akey}.level_rates.{s.levels[li].name}", "%/min", r * 60,
                                          r * 60, None, 0, None,
                                          "kept: its part of a charge is not seen apart at decision points"))
                    continue
                est = self._rate(f"{akey}.level_rates.{s.levels[li].name}", r, fits[li], ("action", a.index))
                items.append(est)
                action_rates[(a.index, li)] = est.value / 60.0
                placed.append((est, action_rates, (a.index, li), 1 / 60.0))
        for a in s.actions:
            akey = f"objects.{s.objects[a.obj].name}.actions.{a.name}"
            if a.until is None:
                est = self._mean(f"{akey}.duration_s", "s", a.duration_s, self._durations.get(a.index, []),
                                 "as the robot lived them, its own lag included")
            else:
                parts = self._timed_parts(a, self._until.get(a.index, []), level_rules, level_default)
                est = self._mean(f"{akey}.duration_s", "s", a.duration_s, parts,
                                 "the timed part: total length less the rest at the level's rate")
                # its own drain is the prior's (not seen apart): the estimate may be off by what
                # that is off by, which no interval of these lengths can tell
                est = replace(est, ci=None)
            items.append(est)
            durations[a.index] = est.value
            placed.append((est, durations, a.index, 1.0))
            variation[a.index] = self._variation(a, akey, items, fits)
        for di, d in enumerate(s.drives):
            if d.sensed is not None:
                continue
            dkey = f"drives.{d.name}"
            sat = self._mean(f"{dkey}.saturation", "", d.saturation, self._plateau.get(di, []))
            items.append(sat)
            saturation[di] = sat.value
            placed.append((sat, saturation, di, 1.0))
            grow = [(t, dx, dt) for t, dx, dt, d1 in self._growth.get(di, []) if d1 < sat.value - 1e-6]
            est = self._growth_rate(f"{dkey}.growth_per_minute", d.growth_per_s, grow)
            items.append(est)
            growth[di] = est.value / 60.0
            placed.append((est, growth, di, 1 / 60.0))
            if d.satisfaction_s > 0 or any(di in a.satisfies for a in s.actions):
                g = growth[di]
                samples = [(t, elapsed - v / g) for t, elapsed, v in self._episodes.get(di, [])
                           if g > 0 and v / g < elapsed and v < sat.value - 1e-6]
                est = self._mean(f"{dkey}.satisfaction_s", "s", d.satisfaction_s, samples)
                items.append(est)
                satisfaction[di] = est.value
                placed.append((est, satisfaction, di, 1.0))
        for ei, ev in enumerate(s.events):
            est = self._event(f"events[{ei}].mean_s", ev.mean_s, self._hits.get(ei, []),
                              self._exact.get(ei, []), self._misses.get(ei, []))
            items.append(est)
            event_means[ei] = est.value
            placed.append((est, event_means, ei, 1.0))
        tables = (durations, variation, action_rates, level_default, level_rules, readings, growth,
                  saturation, satisfaction, event_means)

        def draw(rng: np.random.Generator) -> Scenario:
            """A world whose numbers are drawn from their intervals (normal, sd a quarter of
            the interval's width, of the same sign), the variation as estimated."""
            copies: dict[int, dict[Any, Any]] = {id(d): dict(d) for d in tables}
            for est, table, key, scale in placed:
                if est.ci is None:
                    continue
                sd = (est.ci[1] - est.ci[0]) / (2 * 1.96)
                x = float(rng.normal(est.value, sd)) if sd > 0 else est.value
                copies[id(table)][key] = (x if x * est.value > 0 else est.value * 1e-3) * scale
            return self._scenario(*(copies[id(d)] for d in tables))
        return Estimates(items, self._scenario(*tables), draw)

    # -- levels -----------------------------------------------------------------------------
    def _level(self, li: int) -> LevelFit:
        """The level's fit since its last change (testing for a new one first: in a noisy
        world by the runs' own rates, independent from run to run; in an exact one by the
        fit, whose rates are then exact)."""
        key = f"levels.{self.prior.levels[li].name}"
        track = self._tracks[li]
        fit = track.fit(self.n0, self._fit_from(key))
        if self.change_z <= 0 or self.now - self.window_s <= self._window(key):
            return fit
        exact = not fit.noise
        windows: dict[tuple[float, float], LevelFit] = {}      # one fit of a window serves every regime

        def windowed(a: float, b: float) -> LevelFit:
            if (a, b) not in windows:
                windows[a, b] = track.fit(0.0, a, b)
            return windows[a, b]

        def summary(regime: Regime) -> Summary:
            def f(a: float, b: float) -> tuple[float, float, int] | None:
                if not exact:
                    slopes = track.run_slopes(regime, a, b, track.band(fit.noise))
                    return mean_se(slopes) if slopes else None
                got = windowed(a, b).rates.get(regime)
                return None if got is None or got.measured is None else (got.measured, 0.0, got.count)
            return f
        for regime in list(track.columns):
            before = self._window(key)
            self._check_change(key, summary(regime))
            if self._window(key) != before:
                return track.fit(self.n0, self._fit_from(key))
        return fit

    def _fit_from(self, key: str) -> float:
        """Where a level's fit begins: its last change, or ``readings_horizon_h`` ago."""
        since = self._window(key)
        return max(since, self.now - self.horizon_s) if self.horizon_s > 0 else since

    def _rate(self, key: str, prior_per_s: float, fit: LevelFit, regime: Regime) -> Estimate:
        f = fit.rates.get(regime)
        if f is None:
            return Estimate(key, "%/min", prior_per_s * 60, prior_per_s * 60, None, 0, None)
        ci = None if f.ci is None else (f.ci[0] * 60, f.ci[1] * 60)
        return Estimate(key, "%/min", prior_per_s * 60, f.value * 60,
                        None if f.measured is None else f.measured * 60, f.count, ci,
                        f"from {fit.readings} readings")

    def _noise(self, li: int, fit: LevelFit) -> Estimate:
        lv = self.prior.levels[li]
        prior = lv.reading.noise if lv.reading is not None else 0.0
        key = f"levels.{lv.name}.reading.noise"
        if fit.noise is None:
            return Estimate(key, "", prior, prior, None, 0, None)
        ci = fit.noise_ci
        return Estimate(key, "", prior, fit.noise, fit.noise, fit.readings, ci,
                        "the readings' error about the fitted course")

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
                  if t >= self._window(f"{akey}.duration_s")]
            if len(xs) >= 3:
                m, se, n = mean_se(xs)
                cv = se * math.sqrt(n) / m if m > 0 else 0.0
                cv = cv if cv > EXACT_SPREAD else 0.0       # lengths equal but for their rounding
                k = 1.96 / math.sqrt(2 * (n - 1))
                spread = cv
                items.append(Estimate(f"{key}.spread", "", v.spread, cv, cv, n,
                                      (cv * math.exp(-k), cv * math.exp(k)),
                                      "the runs' coefficient of variation"))
        runs = self._runs.get(a.index, [])
        n = len(runs)
        fails = sum(1 for _, f in runs if f)
        p0, n0 = v.failure_probability, self.n0
        alpha, beta = n0 * p0 + fails, n0 * (1 - p0) + n - fails
        p = alpha / (alpha + beta) if alpha + beta > 0 else p0
        if n:
            # none seen: from 0 to where seeing none had a 2.5 % chance
            lo, hi = beta_interval(alpha, beta) if alpha > 0 else (0.0, 1.0 - 0.025 ** (1 / max(beta, 1e-9)))
            items.append(Estimate(f"{key}.failure_probability", "", p0, p, fails / n, n,
                                  (min(lo, p), max(hi, p)), f"{fails} of {n} runs failed by themselves"))
        rate_spread = v.rate_spread
        for li, _ in a.level_rates:
            between = fits[li].spreads.get(("action", a.index)) if li in fits else None
            if between is not None and a.until is None:
                rate_spread = between
                items.append(Estimate(f"{key}.rate_spread", "", v.rate_spread, between, between, 0, None,
                                      "between runs, less what the readings' noise explains"))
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
            return Estimate(key, "%/min", prior * 60, prior * 60, None, 0, None,
                            "not yet: needs charges from several levels")
        slope, intercept = (float(v) for v in np.polyfit(x, y, 1))
        if slope <= 0:
            return Estimate(key, "%/min", prior * 60, prior * 60, None, len(runs), None,
                            "kept: the charges' lengths do not grow with what they charge")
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
        return Estimate(key, "%/min", prior * 60, value * 60, measured * 60, n, ci,
                        "from how long charges take against what they charge")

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

    # -- the estimated scenario ---------------------------------------------------------------
    def _scenario(self, durations, variation, action_rates, level_default, level_rules, readings,
                  growth, saturation, satisfaction, event_means) -> Scenario:
        s = self.prior
        actions = []
        for a in s.actions:
            d = max(durations.get(a.index, a.duration_s), 0.0)
            v = variation.get(a.index, a.variation)
            if a.level_rates or d != a.duration_s or v != a.variation:
                rates = tuple((li, action_rates.get((a.index, li), r)) for li, r in a.level_rates)
                a = replace(a, duration_s=d, variation=v, level_rates=rates)
            actions.append(a)             # nothing estimated differs: the prior's own
        drives = tuple(replace(d, growth_per_s=max(growth.get(i, d.growth_per_s), 0.0),
                               saturation=max(saturation.get(i, d.saturation), EPS),
                               satisfaction_s=max(satisfaction.get(i, d.satisfaction_s), 0.0))
                       for i, d in enumerate(s.drives))
        levels = tuple(replace(lv, default_rate_per_s=level_default.get(li, lv.default_rate_per_s),
                               rates=tuple(replace(r, rate_per_s=level_rules.get((li, ri), r.rate_per_s))
                                           for ri, r in enumerate(lv.rates)),
                               reading=readings.get(li, lv.reading))
                       for li, lv in enumerate(s.levels))
        events = tuple(replace(ev, mean_s=event_means.get(i, ev.mean_s)) for i, ev in enumerate(s.events))
        return replace(s, actions=tuple(actions), drives=drives, levels=levels, events=events, drift=())


