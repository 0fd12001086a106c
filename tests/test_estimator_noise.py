"""The estimator in a world that is not exact: rates fitted over every reading (numbers worked
by hand), clipping at the bounds that biases nothing, a full battery held rather than
measured, the readings' noise, failure probabilities, intervals of the very estimates, a
change found and an old number forgotten — and, over 20 logs of ``lab_real``, each true
number inside its 95 % interval."""

import math

import numpy as np
import pytest
from record_helpers import lived_run

from maggie_hw.decision.observation import Experience, Observation, kept_readings
from maggie_hw.loop.stats import beta_interval, normal_tail, t_tail
from maggie_hw.planning.estimates import differs
from maggie_hw.planning.estimator import Estimator
from maggie_hw.planning.planner import SimPlanner
from maggie_hw.runs.many import simulate
from maggie_hw.scenario import load_scenario
from maggie_hw.service.readers.calibrate import calibrate

FAR_OFF_PLUGGED = (0, 1, 1)
NEAR_OFF_UNPLUGGED = (1, 1, 0)
NEAR_ON = (2, 0, 0)
BATTERY = 0


def obs(t, states, battery, drives=(0.0, 0.0, 0.0)):
    return Observation(states, drives, t, (battery,))


def rec(lab, action, t0, t1, s0, s1, readings, status="succeeded", follows=False):
    """A record whose battery readings are ``readings``: (time, value) pairs, the first the
    last one taken before it began."""
    rs = tuple((BATTERY, float(t), float(y)) for t, y in readings)
    return Experience(lab.action_index(action), obs(t0, s0, readings[0][1]), obs(t1, s1, readings[-1][1]),
                      status, False, rs, follows)


def estimates(lab, records, strength=0.0):
    return Estimator(lab, strength).fit(records).by_key()


# -- rates from readings ----------------------------------------------------------------------
def test_a_rate_is_least_squares_over_every_reading_of_its_skills(lab):
    """An idle of 30 s read at 0, 10, 20, 30 s: 90, 89.85, 89.40, 89.25. t - mean t = -15, -5,
    5, 15 (sum of squares 500); y - mean y (89.625) = .375, .225, -.225, -.375; the slope is
    sum((t - mean t)(y - mean y)) / 500 = -13.5 / 500 = -0.027 %/s = -1.62 %/min."""
    idle = rec(lab, "idle", 0, 30, NEAR_OFF_UNPLUGGED, NEAR_OFF_UNPLUGGED,
               [(0, 90.0), (10, 89.85), (20, 89.40), (30, 89.25)])
    est = estimates(lab, [idle])["levels.battery.rate_per_minute"]
    assert est.measured == pytest.approx(-1.62) and est.value == pytest.approx(-1.62)
    assert est.ci[0] < est.value < est.ci[1]


def test_consecutive_skills_share_their_readings(lab):
    """idle, then a dance that follows it: one course, each regime its own rate — the idle's
    last reading is the dance's first, read once."""
    idle = rec(lab, "idle", 0, 10, NEAR_ON, NEAR_ON, [(0, 90.0), (10, 89.75)])
    dance = rec(lab, "dance", 10, 70, NEAR_ON, NEAR_ON, [(10, 89.75), (40, 88.25), (70, 86.75)], follows=True)
    est = estimates(lab, [idle, dance])
    assert est["levels.battery.rate_per_minute"].measured == pytest.approx(-1.5)
    assert est["objects.music.actions.dance.level_rates.battery"].measured == pytest.approx(-3.0)
    assert est["levels.battery.rate_per_minute"].note == "from 4 readings"


def test_a_full_battery_on_the_charger_is_held_not_measured(lab):
    """At the dock, full: remain reads 100 throughout — the charger cannot take it further,
    which says nothing of how fast it charges; the go-to that follows leaves the top from its
    first reading: -1.5 % in 30 s."""
    remain = rec(lab, "remain", 0, 60, FAR_OFF_PLUGGED, FAR_OFF_PLUGGED, [(0, 100.0), (60, 100.0)])
    go = rec(lab, "go_to_player", 60, 90, FAR_OFF_PLUGGED, NEAR_OFF_UNPLUGGED, [(60, 100.0), (90, 98.5)],
             follows=True)
    est = estimates(lab, [remain, go])
    assert est["levels.battery.rates[0].rate_per_minute"].measured is None      # not 0: not seen
    assert est["objects.player.actions.go_to_player.level_rates.battery"].measured == pytest.approx(-3.0)


def synthetic_charges(lab, rng, noise, runs=120):
    """Charges that rise at +2 %/min from 94-98 % to the top and are held there, then a go-to
    down at -3 %/min and an idle at -1.5 %/min: readings each second, noisy and clipped at
    100 as a gauge's are."""
    records, t = [], 0.0
    for _ in range(runs):
        start = rng.uniform(94.0, 98.0)
        legs = [("remain", FAR_OFF_PLUGGED, FAR_OFF_PLUGGED, 240.0, 2.0),
                ("go_to_player", FAR_OFF_PLUGGED, NEAR_OFF_UNPLUGGED, 30.0, -3.0),
                ("idle", NEAR_OFF_UNPLUGGED, NEAR_OFF_UNPLUGGED, 120.0, -1.5)]
        level, last = start, None
        for k, (name, s0, s1, length, rate) in enumerate(legs):
            times = np.arange(0.0, length + 1.0)
            truth = np.minimum(level + rate / 60 * times, 100.0)
            y = np.clip(truth + noise * rng.standard_normal(len(times)), 0.0, 100.0)
            readings = list(zip(t + times, y))
            if last is not None:
                readings[0] = last                  # the reading taken before it began
            records.append(rec(lab, name, t, t + length, s0, s1, readings, follows=k > 0))
            level, last, t = truth[-1], readings[-1], t + length
        t += 1000.0
    return records


def naive_slope(records, action_name, lab):
    """What dropping the clipped readings and fitting each run's own line gives."""
    slopes = []
    for r in records:
        if lab.actions[r.action].name != action_name:
            continue
        t = np.array([x[1] for x in r.readings])
        y = np.array([x[2] for x in r.readings])
        keep = y < 100.0
        if keep.sum() >= 3:
            slopes.append(np.polyfit(t[keep], y[keep], 1)[0] * 60)
    return float(np.mean(slopes))


def test_clipping_at_the_top_biases_nothing(lab):
    """Near a full battery a gauge clips the high readings: keeping only the others biases a
    run's slope (the high side is missing). The fit keeps readings by where the level is
    predicted, never by their own noise, and holds the level at the top."""
    records = synthetic_charges(lab, np.random.default_rng(3), noise=0.5)
    est = estimates(lab, records)
    plugged = est["levels.battery.rates[0].rate_per_minute"]
    go = est["objects.player.actions.go_to_player.level_rates.battery"]
    assert plugged.measured == pytest.approx(2.0, rel=0.02) and plugged.ci[0] <= 2.0 <= plugged.ci[1]
    assert go.measured == pytest.approx(-3.0, rel=0.02) and go.ci[0] <= -3.0 <= go.ci[1]
    assert naive_slope(records, "remain", lab) < 2.0 * 0.8            # what the naive fit gets
    assert naive_slope(records, "go_to_player", lab) > -3.0 * 0.9
    noise = est["levels.battery.reading.noise"]
    assert noise.value == pytest.approx(0.5, rel=0.05) and noise.ci[0] <= 0.5 <= noise.ci[1]


# -- statistics worked by hand ----------------------------------------------------------------
def test_intervals_and_tails_by_hand():
    assert beta_interval(1.0, 1.0) == pytest.approx((0.025, 0.975), abs=1e-9)           # uniform
    lo, hi = beta_interval(1.0, 3.0)                     # cdf 1 - (1 - x)^3: quantiles in closed form
    assert (lo, hi) == pytest.approx((1 - 0.975 ** (1 / 3), 1 - 0.025 ** (1 / 3)), abs=1e-9)
    assert t_tail(2.0, 10) == pytest.approx(0.07339, abs=1e-5)                         # tables
    assert t_tail(12.706, 1) == pytest.approx(0.05, abs=1e-4)
    assert normal_tail(1.959964) == pytest.approx(0.05, abs=1e-6)


def test_a_change_is_as_rare_as_a_normal_deviate_beyond_z():
    # two means 4 apart with standard errors 1 (10 values each): t = 2.83, 18 df, p = 0.011
    assert not differs((10.0, 1.0, 10), (14.0, 1.0, 10), 4.0)
    assert differs((10.0, 0.2, 10), (14.0, 0.2, 10), 4.0)                 # t = 14.1
    assert differs((60.0, 0.0, 3), (90.0, 0.0, 3), 4.0)                   # exact: any gap
    assert not differs((60.0, 0.0, 3), (60.0, 0.0, 3), 4.0)
    assert not differs((10.0, 0.2, 4), (14.0, 0.2, 10), 4.0)              # too few to tell
    assert not differs((10.0, math.inf, 1), (14.0, 0.2, 10), 4.0)         # one value: unknown


def test_a_failure_probability_is_a_beta_posterior(lab):
    """3 of 100 navigations failed by themselves (nothing changed); the prior says 0, counted
    as 0.25 runs: Beta(0 + 3, 0.25 + 97): 3 / 100.25."""
    runs = []
    for k in range(100):
        failed = k % 33 == 1                       # runs 1, 34, 67
        after = FAR_OFF_PLUGGED if failed else NEAR_OFF_UNPLUGGED
        runs.append(rec(lab, "go_to_player", 100 * k, 100 * k + 30, FAR_OFF_PLUGGED, after,
                        [(100 * k, 99.0), (100 * k + 30, 97.5)], status="failed" if failed else "succeeded"))
    key = "objects.player.actions.go_to_player.variation.failure_probability"
    p = estimates(lab, runs, strength=0.25)[key]
    assert (p.measured, p.count) == (0.03, 100) and p.value == pytest.approx(3 / 100.25)
    assert p.ci == pytest.approx(beta_interval(3.0, 97.25))
    assert p.note == "3 of 100 runs failed by themselves"


def test_lengths_equal_but_for_their_rounding_do_not_spread(lab):
    """Ten idles of 10 s whose ends, summed from the pieces of their course (0.1 + 0.2 + 9.7
    s), round differently: their coefficient of variation is 0, its interval the point 0 —
    not 1e-15 beside a prior of 0 that calibrate would call outside it."""
    ends = {t0: ((t0 + 0.1) + 0.2) + 9.7 for t0 in (123.456 + 0.1 * k for k in range(10))}
    idles = [rec(lab, "idle", t0, t1, NEAR_OFF_UNPLUGGED, NEAR_OFF_UNPLUGGED, [(t0, 90.0), (t1, 89.75)])
             for t0, t1 in ends.items()]
    lengths = {e.after.time_s - e.before.time_s for e in idles}
    assert len(lengths) > 1                                # the rounding is there
    s = estimates(lab, idles)["objects.player.actions.idle.variation.spread"]
    assert (s.value, s.ci) == (0.0, (0.0, 0.0))


# -- change ------------------------------------------------------------------------------------
def dances(lab, rng, n, start, length, spread=0.0):
    out = []
    for k in range(n):
        t0 = start + 120.0 * k
        d = length * (math.exp(spread * rng.standard_normal() - spread * spread / 2) if spread else 1.0)
        out.append(Experience(lab.action_index("dance"), obs(t0, NEAR_ON, 90.0), obs(t0 + d, NEAR_ON, 90.0),
                              "succeeded", False))
    return out


def test_a_change_is_found_within_the_window_and_the_old_measurements_forgotten(lab):
    """Dances of 60 s for 10 h, then of 90 s (the robot was moved): an hour later only the
    new ones count — with the prior's 60 s as 0.25 of a measurement, (0.25 x 60 + 30 x 90) /
    30.25 — and the change is on record with both estimates. From the moment it is found,
    what is forgotten is what came before the change (the point in the window that splits the
    two most clearly), not before the window: only 90 s dances count."""
    rng = np.random.default_rng(0)
    old = dances(lab, rng, 300, 0.0, 60.0)
    new = dances(lab, rng, 30, 36_000.0, 90.0)
    est = Estimator(lab)
    key = "objects.music.actions.dance.duration_s"
    found = None
    for r in old + new:
        est.add(r)
        if est.records % 10 == 0 or (r in new and found is None):
            got = est.estimates().by_key()[key]
            if found is None and any(c.key == key for c in est.changes):
                found = got
    assert found is not None and found.measured == 90.0           # no 60 s dance among them
    assert 5 <= found.count < 30
    first = next(c for c in est.changes if c.key == key)
    assert first.time_s - est.window_s < 36_000.0 - 120.0 < first.since_s <= 36_000.0 + 120.0
    dance = est.estimates().by_key()[key]
    assert dance.count == 30 and dance.value == pytest.approx((0.25 * 60 + 30 * 90) / 30.25)
    change = next(c for c in est.changes if c.key == key)
    assert 36_000.0 < change.time_s <= 36_000.0 + 3600.0
    assert change.recent[0] > 60.0 and change.old[0] == pytest.approx(60.0)


def test_numbers_changing_together_are_the_world_changing(lab):
    """The robot is moved: dances of 60 s become 90 s and plays of 5 s become 7 s. Two
    numbers changing within the hour is the world changing: every number forgets what came
    before — the CD's mean too, which no test could find changed so soon."""
    near_off, playing = (1, 1, 0), (2, 0, 0)
    records, t, k = [], 0.0, 0
    while t < 20_000.0 + 4_000.0:
        moved = t >= 20_000.0
        d, p = (90.0, 7.0) if moved else (60.0, 5.0)
        ends = k % (4 if moved else 20) == 0          # the CD ends during this dance
        records.append(Experience(lab.action_index("play"), obs(t, near_off, 90.0),
                                  obs(t + p, playing, 90.0), "succeeded", False))
        t += p
        records.append(Experience(lab.action_index("dance"), obs(t, playing, 90.0),
                                  obs(t + d, near_off if ends else playing, 90.0),
                                  "failed" if ends else "succeeded", False))
        t += d + 5.0
        k += 1
    est = Estimator(lab)
    for r in records:
        est.add(r)
        if est.records % 20 == 0:
            est.estimates()
    world = [c for c in est.changes if c.key == "world"]
    assert len(world) == 1 and 20_000.0 - 3600.0 <= world[0].since_s <= 20_000.0 + 600.0
    got = est.estimates().by_key()
    exposures = sum(1 for r in records if r.after.time_s >= est.world_since)   # plays and dances
    assert got["events[0].mean_s"].count == exposures          # only what came after
    assert got["objects.player.actions.play.duration_s"].measured == pytest.approx(7.0)


def test_no_change_is_found_in_a_world_that_only_varies(lab):
    rng = np.random.default_rng(1)
    est = Estimator(lab)
    for r in dances(lab, rng, 720, 0.0, 60.0, spread=0.15):          # 24 h of dances that vary
        est.add(r)
        if est.records % 20 == 0:
            est.estimates()
    assert est.changes == []


# -- the planner plans for the spread ------------------------------------------------------------
def test_the_planner_plans_in_the_world_as_estimated_with_its_variation(lab):
    real = load_scenario("lab_real")
    planner = SimPlanner(lab, np.random.SeedSequence(0))
    world = planner.planning_world(real)
    go = world.actions[world.action_index("go_to_player")]
    assert go.variation == real.actions[real.action_index("go_to_player")].variation
    assert world.levels[0].reading is None                # 0.3 % of noise: under a tenth of a bin
    noisy = planner.planning_world(load_scenario("lab_real", overrides={"levels": {"battery": {
        "reading": {"noise": 2.0}}}}))
    assert noisy.levels[0].reading.noise == 2.0


# -- over twenty logs of the real lab ------------------------------------------------------------
def test_calibrating_on_twenty_real_lab_logs_covers_each_true_number_and_its_own_estimate():
    """The acceptance of the estimator: over 20 seeds of 6 h of the real lab (a noisy gauge,
    navigations that vary and fail, drains that differ from run to run, a fading battery),
    each true number lies inside the 95 % interval calibrate reports in at least 18, and
    each estimate always lies inside its own interval. And the intervals mean something: a
    number whose truth is not 0 has its mean half-width within three times the spread of its
    estimates from seed to seed, and no bias beyond a quarter of that half-width (an
    interval made 50 times wider, or a failure count left out, passed the coverage alone:
    14 of 31 numbers were covered trivially, by a truth of 0 or no width)."""
    world, prior = load_scenario("lab_real"), load_scenario("lab")
    truth = {e.key: e.prior for e in Estimator(world, 0.0).fit([]).items}
    r = world.levels[0].reading
    truth["levels.battery.reading.noise"] = math.hypot(r.noise, r.resolution / math.sqrt(12))
    for a in world.actions:
        key = f"objects.{world.objects[a.obj].name}.actions.{a.name}.variation"
        truth[f"{key}.failure_probability"] = a.variation.failure_probability
        truth[f"{key}.spread"] = a.variation.spread
    inside: dict[str, list[bool]] = {}
    errors: dict[str, list[float]] = {}
    halves: dict[str, list[float]] = {}
    for seed in range(20):
        steps = []
        simulate(world, "random", seed, hours={"explore": 6.0, "exploit": 0.0}, on_step=steps.append,
                 prior=prior)
        records, follows = [], False
        for s in steps:
            if s.status in ("succeeded", "failed"):
                readings = kept_readings(s.info.get("readings", ()))
                records.append(Experience(s.decision.action, s.before, s.after, s.status,
                                          bool(s.info.get("depleted")), readings, follows))
            follows = s.status in ("succeeded", "failed")
        for c in calibrate(prior, records):
            e = c.estimate
            if e.ci is None:
                continue
            assert e.ci[0] - 1e-9 <= e.value <= e.ci[1] + 1e-9, e
            if e.key in truth and not e.note.startswith("the timed part"):
                inside.setdefault(e.key, []).append(e.ci[0] - 1e-9 <= truth[e.key] <= e.ci[1] + 1e-9)
                if truth[e.key] != 0:
                    errors.setdefault(e.key, []).append((e.value - truth[e.key]) / abs(truth[e.key]))
                    halves.setdefault(e.key, []).append((e.ci[1] - e.ci[0]) / 2 / abs(truth[e.key]))
    missed = {k: v.count(False) for k, v in inside.items() if v.count(False) > len(v) - 18}
    assert len(inside) >= 25 and missed == {}, missed
    measured = [k for k in errors if len(errors[k]) >= 10 and max(halves[k]) > 0]
    assert len(measured) >= 12, measured                          # not covered by being 0
    for key in measured:
        spread = math.sqrt(sum(x * x for x in errors[key]) / len(errors[key]))
        half = sum(halves[key]) / len(halves[key])
        assert half <= 3 * max(spread, 0.01), (key, "too wide", half, spread)
        bias = sum(errors[key]) / len(errors[key])
        assert abs(bias) <= max(0.25 * half, 0.002), (key, "biased", errors[key])


def test_a_level_is_fitted_over_the_last_hours_of_readings_only():
    """readings_horizon_h bounds what each estimate refits (a robot living for weeks must not
    plan slower every day): in the exact lab the rates are the same, from fewer stretches;
    calibrate, which runs once over a whole log, reads every reading."""
    lab = load_scenario("lab")
    experience = lived_run("lab", "lab", {"explore": 3.0, "exploit": 0.0}, seed=0)[1]
    key = "levels.battery.rate_per_minute"
    whole = Estimator(lab, 0.0, horizon_h=0.0).fit(experience).by_key()[key]
    last = Estimator(lab, 0.0, horizon_h=1.0).fit(experience).by_key()[key]
    assert whole.value == pytest.approx(-1.5, abs=1e-9) and last.value == pytest.approx(-1.5, abs=1e-9)
    assert 0 < last.count < whole.count
    default = Estimator(lab, 0.0).fit(experience).by_key()[key]     # 12 h: all of these 3 h
    assert default.count == whole.count


def test_the_cds_mean_from_sixteen_oql_runs_of_the_lab_is_the_lab_s():
    """Event means were counted by whole steps: a CD that ended 10 s into a 40-minute charge
    was 40 minutes of exposure, and 16 oql simulator logs of the lab gave 1,394 s for the
    lab's 1,200. Timed where each change was seen (the simulated world's own log), the 16
    runs pooled give the CD's mean within 5 % — every end an exact event."""
    from maggie_hw.planning.estimates import map_rate

    lab = load_scenario("lab")
    censored, exact, misses = [], [], []
    for seed in range(16):
        est = Estimator(lab, strength=0.0, horizon_h=0.0, memory_h=0.0)
        for record in lived_run("lab", "lab", {"explore": 6.0, "exploit": 6.0}, seed, "oql")[1]:
            est.add(record)
        censored += [x for _, x in est._hits.get(0, [])]
        exact += [x for _, x in est._exact.get(0, [])]
        misses += [x for _, x in est._misses.get(0, [])]
    assert not censored and len(exact) > 200
    mean = 1.0 / map_rate(censored, misses, 1.0, 0.0, exact)
    assert abs(mean - 1200.0) < 0.05 * 1200.0, mean
