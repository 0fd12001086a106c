"""Estimate a scenario's numbers from what the robot lived, starting from a prior.

The structure of the world is known (the scenario file); its numbers are what this module
measures, each from the decision points the robot observed (object states, drives, levels
and the time, before and after every skill that ran):

===================  ==========================================================  ==========
number               measured from                                                 combined
===================  ==========================================================  ==========
action duration      the length of each skill that succeeded (no ``until``)        mean
level rate           level change / time over a skill under one rate regime        per time
                     (an action's own rate, or the level's rule for the states)
drive growth         drive change / time where the drive grew freely               per time
drive saturation     a drive that stayed put above 0 over a skill                  mean
satisfaction time    time from a satisfaction to the drive growing again, less     mean
                     the part its value shows it has grown
event mean           how often the event's condition ended while it held           MAP, Gamma
                     (interval-censored: the decision points bracket it)           prior
charge-like actions  (``until`` a level target) the total length, less the time    mean
                     the level's rate gives for the rest: their timed part
===================  ==========================================================  ==========

Each estimate combines the prior's number, counted as ``prior_strength`` observations,
with the measurements; each carries the measurements' count and a 95 % interval. Numbers
that decision points cannot show (the level rate during a charge's drive to the dock, say)
keep the prior's value and say so.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace

import numpy as np

from maggie_hw.decision.observation import Experience
from maggie_hw.loop.outcomes import SUCCEEDED
from maggie_hw.loop.stats import t975
from maggie_hw.scenario.model import ActionSpec, Scenario

EPS = 1e-6


@dataclass(frozen=True)
class Estimate:
    key: str                         # the scenario file's key, e.g. drives.boredom.growth_per_minute
    unit: str
    prior: float
    value: float                     # the prior and the measurements combined
    measured: float | None           # from the measurements alone
    count: int
    ci: tuple[float, float] | None   # 95 % interval of the measured value
    note: str = ""


@dataclass
class Estimates:
    items: list[Estimate]
    scenario: Scenario               # the prior with every estimated number put in

    def by_key(self) -> dict[str, Estimate]:
        return {e.key: e for e in self.items}

    def values(self) -> dict[str, float]:
        return {e.key: e.value for e in self.items}


def _interval(samples: Sequence[float]) -> tuple[float, float] | None:
    n = len(samples)
    if n < 2:
        return None
    samples = [float(x) for x in samples]
    m = sum(samples) / n
    sd = math.sqrt(sum((x - m) ** 2 for x in samples) / (n - 1))
    h = t975(n - 1) * sd / math.sqrt(n)
    return m - h, m + h


def _apply(states: Sequence[int], transitions: Sequence) -> list[int]:
    out = list(states)
    for tr in transitions:
        tr.apply(out)
    return out


class Estimator:
    """Fits ``prior``'s numbers to experience. ``add`` sorts each record into the samples of
    the numbers it shows (once: the cost of an estimate does not grow with a long life);
    ``estimates`` combines them with the prior. ``fit`` does both for a whole history."""

    def __init__(self, prior: Scenario, strength: float | None = None) -> None:
        self.prior = prior
        self.n0 = prior.personality.model_based.prior_strength if strength is None else strength
        self.records = 0
        self._pieces: dict[tuple[str, int, int], list[tuple[float, float]]] = {}
        self._durations: dict[int, list[float]] = {}
        self._until: dict[int, list[tuple[int, float, float]]] = {}
        self._plateau: dict[int, list[float]] = {}
        self._growth: dict[int, list[tuple[float, float, float]]] = {}
        self._episodes: dict[int, list[tuple[float, float]]] = {}
        self._since: dict[int, float] = {}
        self._hits: dict[int, list[float]] = {}
        self._misses: dict[int, list[float]] = {}

    def fit(self, experience: Sequence[Experience]) -> Estimates:
        fresh = Estimator(self.prior, self.n0)
        for e in experience:
            fresh.add(e)
        return fresh.estimates()

    # -- sorting one record ---------------------------------------------------------------
    def add(self, e: Experience) -> None:
        self.records += 1
        s = self.prior
        a = s.actions[e.action]
        for di in range(len(s.drives)):                 # satisfaction episodes: in time order
            d = e.after.drives[di]
            if di in self._since and d > EPS:
                if not self._satisfied(e, di):
                    self._episodes.setdefault(di, []).append((e.after.time_s - self._since[di], d))
                del self._since[di]
            if self._satisfied(e, di):
                self._since[di] = e.after.time_s
        dt = e.after.time_s - e.before.time_s
        if dt <= 0:
            return
        for regime, dx, t in self._level_pieces(e):
            self._pieces.setdefault(regime, []).append((dx, t))
        if e.status == SUCCEEDED and not e.depleted:
            if a.until is None:
                self._durations.setdefault(a.index, []).append(dt)
            else:
                self._until.setdefault(a.index, []).extend(self._until_run(a, e))
        for di, drive in enumerate(s.drives):
            if drive.sensed is not None:
                continue
            d0, d1 = e.before.drives[di], e.after.drives[di]
            if self._satisfied(e, di) or d0 <= EPS:
                continue
            if abs(d1 - d0) < 1e-9:
                self._plateau.setdefault(di, []).append(d1)
            elif d1 > d0:
                self._growth.setdefault(di, []).append((d1 - d0, dt, d1))
        for ei, ev in enumerate(s.events):
            during = self._during(e)
            if e.depleted or not ev.while_.holds(during) or not ev.while_.holds(self._outcome(a, during)):
                continue                     # not exposed, or the skill itself ends the condition
            (self._misses if ev.while_.holds(e.after.states) else self._hits).setdefault(ei, []).append(dt)

    # -- the estimate of one number -----------------------------------------------------
    def _mean(self, key: str, unit: str, prior: float, samples: list[float], note: str = "") -> Estimate:
        n = len(samples)
        value = prior if self.n0 + n == 0 else (self.n0 * prior + sum(samples)) / (self.n0 + n)
        return Estimate(key, unit, prior, value, sum(samples) / n if n else None, n,
                        _interval(samples), note)

    def _rate(self, key: str, unit: str, scale: float, prior: float,
              pieces: list[tuple[float, float]]) -> Estimate:
        """A rate from (change, time) pieces, time-weighted; reported times ``scale``."""
        n = len(pieces)
        if not n:
            return Estimate(key, unit, prior * scale, prior * scale, None, 0, None)
        total_dt = sum(dt for _, dt in pieces)
        measured = sum(dx for dx, _ in pieces) / total_dt
        pseudo = self.n0 * total_dt / n
        value = (pseudo * prior + measured * total_dt) / (pseudo + total_dt)
        ci = _interval([dx / dt * scale for dx, dt in pieces])
        return Estimate(key, unit, prior * scale, value * scale, measured * scale, n, ci)

    # -- combining them ---------------------------------------------------------------------
    def estimates(self) -> Estimates:
        s = self.prior
        items: list[Estimate] = []
        durations: dict[int, float] = {}
        action_rates: dict[tuple[int, int], float] = {}
        level_default: dict[int, float] = {}
        level_rules: dict[tuple[int, int], float] = {}
        growth: dict[int, float] = {}
        saturation: dict[int, float] = {}
        satisfaction: dict[int, float] = {}
        event_means: dict[int, float] = {}
        pieces = self._pieces
        slopes: dict[tuple[int, int], list[tuple[float, float]]] = {}
        for ai, runs in self._until.items():
            until = s.actions[ai].until
            assert until is not None
            for ri, gain, total in runs:
                if ri >= 0:
                    slopes.setdefault((until.level, ri), []).append((gain, total))
        for li, lv in enumerate(s.levels):
            base = f"levels.{lv.name}"
            est = self._rate(f"{base}.rate_per_minute", "%/min", 60.0, lv.default_rate_per_s,
                             pieces.get(("default", li, -1), []))
            items.append(est)
            level_default[li] = est.value / 60.0
            for ri, rule in enumerate(lv.rates):
                key = f"{base}.rates[{ri}].rate_per_minute"
                direct = pieces.get(("rule", li, ri), [])
                if not direct and (li, ri) in slopes:
                    est = self._from_slope(key, rule.rate_per_s, slopes[(li, ri)])
                else:
                    est = self._rate(key, "%/min", 60.0, rule.rate_per_s, direct)
                items.append(est)
                level_rules[(li, ri)] = est.value / 60.0
        for a in s.actions:
            akey = f"objects.{s.objects[a.obj].name}.actions.{a.name}"
            for li, r in a.level_rates:
                if a.until is not None:
                    items.append(Estimate(f"{akey}.level_rates.{s.levels[li].name}", "%/min", r * 60,
                                          r * 60, None, 0, None,
                                          "kept: its part of a charge is not seen apart at decision points"))
                    continue
                est = self._rate(f"{akey}.level_rates.{s.levels[li].name}", "%/min", 60.0, r,
                                 pieces.get(("action", a.index, li), []))
                items.append(est)
                action_rates[(a.index, li)] = est.value / 60.0
        for a in s.actions:
            akey = f"objects.{s.objects[a.obj].name}.actions.{a.name}.duration_s"
            if a.until is None:
                est = self._mean(akey, "s", a.duration_s, self._durations.get(a.index, []))
            else:
                parts = self._timed_parts(a, self._until.get(a.index, []), level_rules, level_default)
                est = self._mean(akey, "s", a.duration_s, parts,
                                 "the timed part: total length less the rest at the level's rate")
            items.append(est)
            durations[a.index] = est.value
        for di, d in enumerate(s.drives):
            if d.sensed is not None:
                continue
            dkey = f"drives.{d.name}"
            sat = self._mean(f"{dkey}.saturation", "", d.saturation, self._plateau.get(di, []))
            items.append(sat)
            saturation[di] = sat.value
            grow = [(dx, dt) for dx, dt, d1 in self._growth.get(di, []) if d1 < sat.value - 1e-6]
            est = self._rate(f"{dkey}.growth_per_minute", "/min", 60.0, d.growth_per_s, grow)
            items.append(est)
            growth[di] = est.value / 60.0
            if d.satisfaction_s > 0 or any(di in a.satisfies for a in s.actions):
                g = growth[di]
                samples = [elapsed - v / g for elapsed, v in self._episodes.get(di, [])
                           if g > 0 and v / g < elapsed and v < sat.value - 1e-6]
                est = self._mean(f"{dkey}.satisfaction_s", "s", d.satisfaction_s, samples)
                items.append(est)
                satisfaction[di] = est.value
        for ei, ev in enumerate(s.events):
            est = self._event(f"events[{ei}].mean_s", ev.mean_s, self._hits.get(ei, []),
                              self._misses.get(ei, []))
            items.append(est)
            event_means[ei] = est.value
        return Estimates(items, self._scenario(durations, action_rates, level_default, level_rules,
                                               growth, saturation, satisfaction, event_means))

    # -- which experience shows what --------------------------------------------------------
    def _during(self, e: Experience) -> list[int]:
        """The object states while the skill ran: after its collateral transitions."""
        return _apply(e.before.states, self.prior.actions[e.action].collateral)

    def _level_pieces(self, e: Experience):
        """(regime, level change, time) for every level under one rate over the whole skill."""
        s = self.prior
        a = s.actions[e.action]
        if e.depleted or a.until is not None or not e.before.levels or not e.after.levels:
            return
        during = self._during(e)
        if tuple(self._outcome(a, during)) != tuple(e.after.states):
            return                                       # something else happened: an event
        own = dict(a.level_rates)
        dt = e.after.time_s - e.before.time_s
        for li, lv in enumerate(s.levels):
            x0, x1 = e.before.levels[li], e.after.levels[li]
            if not lv.minimum + EPS < x1 < lv.maximum - EPS:
                continue                                 # held at a bound: the rate does not show
            if li in own:
                yield ("action", a.index, li), x1 - x0, dt
            else:
                ri = next((k for k, r in enumerate(lv.rates) if r.when.holds(during)), -1)
                yield ("rule" if ri >= 0 else "default", li, ri), x1 - x0, dt

    @staticmethod
    def _outcome(a: ActionSpec, during: list[int]) -> list[int]:
        out = list(during)
        for branch in a.outcomes:
            if branch.when.holds(out):
                out[a.obj] = branch.state
                break
        return out

    def _until_run(self, a: ActionSpec, e: Experience) -> list[tuple[int, float, float]]:
        """(rule index of the rest, level still to gain, total length) of a success of an
        action that runs until a level target; none when its timed part met the target."""
        until = a.until
        assert until is not None
        li = until.level
        if not e.before.levels or e.before.levels[li] + dict(a.level_rates).get(li, 0.0) * a.duration_s \
                >= until.at_least:
            return []
        lv = self.prior.levels[li]
        ri = next((k for k, r in enumerate(lv.rates) if r.when.holds(e.after.states)), -1)
        return [(ri, until.at_least - e.before.levels[li], e.after.time_s - e.before.time_s)]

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
        ci = (60.0 / (slope + h), 60.0 / (slope - h)) if slope > h else None
        return Estimate(key, "%/min", prior * 60, value * 60, measured * 60, n, ci,
                        "from how long charges take against what they charge")

    @staticmethod
    def _timed_parts(a: ActionSpec, runs: Sequence[tuple[int, float, float]],
                     rules: dict[tuple[int, int], float], defaults: dict[int, float]) -> list[float]:
        """For an action that runs until a level target, its timed part from each success:
        total length = d + (target - start - r_a d) / r_rest, r_a the action's own rate."""
        assert a.until is not None
        li = a.until.level
        r_a = dict(a.level_rates).get(li, 0.0)
        out = []
        for ri, gain, total in runs:
            r_rest = rules[(li, ri)] if ri >= 0 else defaults[li]
            if r_rest > 0 and abs(1 - r_a / r_rest) > 1e-9:
                out.append((total - gain / r_rest) / (1 - r_a / r_rest))
        return out

    def _satisfied(self, e: Experience, di: int) -> bool:
        return e.status == SUCCEEDED and di in self.prior.actions[e.action].satisfies

    def _event(self, key: str, prior_mean: float, hit: list[float], miss: list[float]) -> Estimate:
        """MAP of the rate of a memoryless event from interval-censored exposures."""
        n0 = self.n0
        # Gamma(n0 + 1, n0 x prior mean): its mode is the prior's rate, as if n0 events had
        # been seen in n0 prior means of exposure
        lam = _map_rate(hit, miss, n0 + 1.0, n0 * prior_mean)
        value = 1.0 / lam
        measured = ci = None
        if hit:
            lam_data = _map_rate(hit, miss, 1.0, 0.0)
            info = _fisher(hit, lam_data)
            measured = 1.0 / lam_data
            if info > 0:
                se = 1.0 / (lam_data * math.sqrt(info))
                ci = (measured * math.exp(-1.96 * se), measured * math.exp(1.96 * se))
        return Estimate(key, "s", prior_mean, value, measured, len(hit) + len(miss), ci,
                        f"{len(hit)} seen in {sum(hit) + sum(miss):.0f} s of exposure")

    # -- the estimated scenario ---------------------------------------------------------------
    def _scenario(self, durations, action_rates, level_default, level_rules, growth, saturation,
                  satisfaction, event_means) -> Scenario:
        s = self.prior
        actions = tuple(replace(a, duration_s=max(durations.get(a.index, a.duration_s), 0.0),
                                level_rates=tuple((li, action_rates.get((a.index, li), r))
                                                  for li, r in a.level_rates))
                        if a.level_rates or max(durations.get(a.index, a.duration_s), 0.0) != a.duration_s
                        else a                  # nothing estimated differs: the prior's own
                        for a in s.actions)
        drives = tuple(replace(d, growth_per_s=max(growth.get(i, d.growth_per_s), 0.0),
                               saturation=max(saturation.get(i, d.saturation), EPS),
                               satisfaction_s=max(satisfaction.get(i, d.satisfaction_s), 0.0))
                       for i, d in enumerate(s.drives))
        levels = tuple(replace(lv, default_rate_per_s=level_default.get(li, lv.default_rate_per_s),
                               rates=tuple(replace(r, rate_per_s=level_rules.get((li, ri), r.rate_per_s))
                                           for ri, r in enumerate(lv.rates)))
                       for li, lv in enumerate(s.levels))
        events = tuple(replace(ev, mean_s=event_means.get(i, ev.mean_s)) for i, ev in enumerate(s.events))
        return replace(s, actions=actions, drives=drives, levels=levels, events=events)


def _score(hit: Sequence[float], miss_total: float, shape: float, rate: float) -> Callable[[float], float]:
    h = np.asarray(hit, dtype=float)

    def g(lam: float) -> float:
        """Derivative of the log posterior in lambda (decreasing)."""
        x = lam * h
        return float(np.sum(h * np.exp(-x) / -np.expm1(-x))) - miss_total + (shape - 1) / lam - rate
    return g


def _map_rate(hit: Sequence[float], miss: Sequence[float], shape: float, rate: float) -> float:
    """The posterior mode of an exponential rate, given exposures that ended in the event
    (``hit``, each bracketed by its skill) or not (``miss``), and a Gamma(shape, rate) prior."""
    miss_total = float(sum(miss))
    if not hit and shape <= 1:
        return 1.0 / max(miss_total, 1.0)            # never seen: not faster than once per exposure
    g = _score(hit, miss_total, shape, rate)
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


def _fisher(hit: Sequence[float], lam: float) -> float:
    h = np.asarray(hit, dtype=float)
    x = lam * h
    return float(np.sum(h * h * np.exp(-x) / np.expm1(-x) ** 2))
