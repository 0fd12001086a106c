"""The world's imperfections (docs/results.md): variation and failures by themselves, a gauge that
reads a level with noise and a resolution, an `until` that ends on the gauge, a battery that
fades, numbers that drift — each against numbers worked by hand, and an exact world left
exactly as it was."""

import math

import numpy as np
import pytest

from maggie_hw.errors import ScenarioError
from maggie_hw.runs.many import simulate
from maggie_hw.scenario import load_scenario, parse_scenario
from maggie_hw.scenario.model import Reading, Variation
from maggie_hw.sim.activity import FAILED_BY_ITSELF, duration_factor
from maggie_hw.sim.gauge import Z_MAX, Gauge
from maggie_hw.sim.world import World
from maggie_hw.vocabulary import FAILED, SUCCEEDED

from conftest import lab_text

NO_CD_END = ("mean_s = 1200", "mean_s = 1e15")
BATTERY_LINE = ('depletion = { unless = { dock = "plugged" }, set = { dock = "plugged", player = "far" }, '
                'inactive_s = 600 }\n')


def lab_with(*replacements, extra_battery: str = "") -> str:
    text = lab_text()
    for old, new in replacements:
        assert old in text, old
        text = text.replace(old, new)
    return text.replace(BATTERY_LINE, BATTERY_LINE + extra_battery)


def world(text, seed=0):
    return World(parse_scenario(text, "<imperfect lab>"), np.random.default_rng(seed))


GO_TO = '''level_rates = { battery = -3.0 }             # moving
'''


# -- an exact world stays exact --------------------------------------------------------------
def test_variation_all_zero_changes_nothing_bit_for_bit(lab):
    zeros = lab_with((GO_TO, GO_TO + "variation = { spread = 0.0, failure_probability = 0.0 }\n"),
                     extra_battery="fade_per_cycle = 0.0\n")
    s = parse_scenario(zeros, "<zeros>")
    assert not s.imperfect
    hours = {"explore": 1.0, "exploit": 1.0}
    a, b = simulate(lab, "oql", 3, hours=hours), simulate(s, "oql", 3, hours=hours)
    assert {p: m.as_dict() for p, m in a.phases.items()} == {p: m.as_dict() for p, m in b.phases.items()}


# -- variation and failure by itself ----------------------------------------------------------
def test_a_run_that_fails_by_itself_takes_its_time_and_rates_and_changes_nothing():
    w = world(lab_with(NO_CD_END, (GO_TO, GO_TO + "variation = { failure_probability = 0.99 }\n")))
    s = w.scenario
    r = w.run(s.action_index("go_to_player"))
    assert (r.status, r.reason, r.ended_s) == (FAILED, FAILED_BY_ITSELF, 30.0)
    # no collateral (still plugged), no own result (still far); 30 s of driving at -3 %/min
    assert s.state_names(w.states) == {"player": "far", "music": "not_listening", "dock": "plugged"}
    assert w.levels[0] == pytest.approx(98.5)


def test_a_missed_code_shows_at_its_failure_time():
    play = '''collateral = { music = "listening" }
succeeds_if = { music = "listening" }
'''
    missed = "variation = { failure_probability = 0.99, failure_s = 15 }\n"
    w = world(lab_with(NO_CD_END, (play, play + missed)))
    s = w.scenario
    w.run(s.action_index("go_to_player"))
    r = w.run(s.action_index("play"))
    assert (r.status, r.ended_s - r.started_s) == (FAILED, 15.0)
    assert s.state_names(w.states)["music"] == "not_listening"      # the player never started


def test_a_runs_length_and_drain_are_drawn_from_its_own_stream():
    """The timed part is duration_s x a factor of mean 1 and coefficient of variation 0.2
    (lognormal: exp(s z - s^2 / 2), s^2 = ln(1 + 0.2^2)); the drain x one of 0.1; both drawn,
    in that order, from the action's own stream — so they do not depend on any other action."""
    text = lab_with(NO_CD_END, (GO_TO, GO_TO + "variation = { spread = 0.2, rate_spread = 0.1 }\n"))
    s = parse_scenario(text, "<varied>")
    rng = np.random.default_rng(5)
    w = World(s, rng)
    own = np.random.default_rng(5).spawn(1)[0]
    own.integers(2 ** 63)                                  # the gauges' key comes first
    stream = own.spawn(len(s.actions))[s.action_index("go_to_player")]
    z1, z2 = stream.standard_normal(), stream.standard_normal()
    length = 30.0 * math.exp(math.sqrt(math.log1p(0.04)) * z1 - math.log1p(0.04) / 2)
    rate = -3.0 * math.exp(math.sqrt(math.log1p(0.01)) * z2 - math.log1p(0.01) / 2)
    r = w.run(s.action_index("go_to_player"))
    assert r.ended_s == pytest.approx(length, rel=1e-12)
    assert w.levels[0] == pytest.approx(100.0 + rate * length / 60.0, rel=1e-12)


def test_duration_factors_have_the_mean_and_spread_asked_for():
    rng = np.random.default_rng(0)
    for law in ("lognormal", "uniform"):
        x = np.array([duration_factor(rng, Variation(spread=0.15, law=law)) for _ in range(40_000)])
        assert x.mean() == pytest.approx(1.0, abs=0.005) and x.std() == pytest.approx(0.15, abs=0.005)
    u = np.array([duration_factor(rng, Variation(spread=0.2, law="uniform")) for _ in range(1000)])
    half = math.sqrt(3) * 0.2
    assert u.min() >= 1 - half and u.max() <= 1 + half


# -- the gauge --------------------------------------------------------------------------------
def test_a_gauge_rounds_clips_and_takes_its_samples_at_its_own_times(lab):
    g = Gauge(Reading(noise=0.0, resolution=0.5, period_s=1.0), lab.levels[0], key=7)
    assert g.reading(3, 73.26) == 73.5 and g.reading(3, 73.24) == 73.0
    assert g.reading(3, 100.2) == 100.0 and g.reading(3, -0.4) == 0.0
    times = [g.time(k) for k in range(6)]
    assert times[0] == 0.0 and all(k < times[k] < k + 1 for k in range(1, 6))
    assert g.latest(times[3]) == 3 and g.latest(times[3] - 1e-6) == 2
    assert g.between(times[1], times[4]) == [2, 3, 4]


def test_a_noisy_gauge_reads_the_truth_plus_a_bounded_normal_error(lab):
    g = Gauge(Reading(noise=0.5, resolution=0.0, period_s=1.0), lab.levels[0], key=11)
    err = np.array([g.reading(k, 50.0) - 50.0 for k in range(20_000)])
    assert abs(err.mean()) < 0.015 and err.std() == pytest.approx(0.5, rel=0.02)
    assert np.abs(err).max() <= 0.5 * Z_MAX
    full = np.array([g.reading(k, 100.0) for k in range(2000)])
    assert full.max() == 100.0 and 0.45 < (full == 100.0).mean() < 0.55    # a full battery: clipped


def test_the_robot_sees_readings_and_the_world_keeps_the_truth():
    w = world(lab_with(NO_CD_END, extra_battery="reading = { noise = 0.3, resolution = 0.1 }\n"))
    s = w.scenario
    w.run(s.action_index("go_to_player"))
    obs = w.observation()
    k, read = w.latest_reading(0)
    g = w.gauges[0]
    assert obs.levels == (read,) and g.time(k) <= w.t < g.time(k + 1)
    truth = 98.5 + 0.05 * (w.t - g.time(k))                   # -3 %/min back to the sample
    assert read == pytest.approx(round((truth + 0.3 * g.deviate(k)) / 0.1) * 0.1)
    assert w.levels[0] == pytest.approx(98.5)                  # the truth
    assert obs.drives[2] == pytest.approx(0.4 * (100 - read))  # energy from the reading
    assert w.drive_values()[2] == pytest.approx(0.4 * 1.5)     # ... the world's from the truth


def test_a_charge_ends_at_the_first_sample_that_reads_full():
    w = world(lab_with(NO_CD_END, ("initial = 100.0", "initial = 90.0"),
                       extra_battery="reading = { noise = 0.5, resolution = 0.1 }\n"))
    s = w.scenario
    w.run(s.action_index("go_to_player"))
    start = w.t
    r = w.run(s.action_index("charge"))
    g = w.gauges[0]
    k = g.latest(r.ended_s)
    assert g.time(k) == pytest.approx(r.ended_s, abs=1e-9) and r.status == SUCCEEDED
    # each sample after the drive to the dock read below 100; this one reads 100
    readings = w.readings_between(start, r.ended_s)
    plugged_from = start + 30.0
    assert readings[-1][2] == 100.0
    assert all(y < 100.0 for _, t, y in readings[:-1] if t > plugged_from)
    assert w.levels[0] < 100.0 + 1e-9 and w.levels[0] > 100.0 - 0.5 * Z_MAX


def test_an_action_reads_every_sample_it_ran_through():
    w = world(lab_with(NO_CD_END, extra_battery="reading = { noise = 0.3, period_s = 2.0 }\n"))
    s = w.scenario
    r = w.run(s.action_index("go_to_player"))
    got = w.readings_between(r.started_s, r.ended_s)
    g = w.gauges[0]
    assert [t for _, t, _ in got] == [g.time(k) for k in [0] + g.between(0.0, 30.0)]
    assert len(got) == 15                 # sample 0 (at the start), then k = 1..14: t_k in (2k, 2k + 2)


# -- fade and drift ---------------------------------------------------------------------------
def test_a_fading_battery_drains_faster_after_each_cycle():
    """fade 0.1 per cycle: after one refill every drain is 1 / 0.9 as fast."""
    w = world(lab_with(NO_CD_END, ("initial = 100.0", "initial = 99.0"),
                       extra_battery="fade_per_cycle = 0.1\n"))
    s = w.scenario
    w.run(s.action_index("remain"))                          # plugged: refilled to 100 on the way
    assert (w.cycles[0], w.capacity[0]) == (1, pytest.approx(0.9))
    w.run(s.action_index("go_to_player"))
    assert w.levels[0] == pytest.approx(100.0 - 3.0 / 0.9 * 0.5)


def test_a_drift_changes_the_worlds_numbers_at_its_hour():
    text = lab_with(NO_CD_END).replace("[personality]", '''[[drift]]
at_hours = 0.25
set = { "drives.boredom.growth_per_minute" = 8.0, "objects.player.actions.idle.duration_s" = 20, \
"levels.battery.rate_per_minute" = -3.0 }

[personality]''', 1)
    w = world(text)
    s = w.scenario
    w.run(s.action_index("go_to_player"))
    for _ in range(87):                                       # idle 10 s until 900 s
        w.run(s.action_index("idle"))
    assert w.t == pytest.approx(900.0)
    before = w.levels[0]
    r = w.run(s.action_index("idle"))
    assert r.ended_s - r.started_s == 20.0                    # the new number
    assert before - w.levels[0] == pytest.approx(3.0 * 20 / 60)     # the new drain, not 1.5 / min
    assert w.drives.grown[0] == pytest.approx(min(4.0 * 15, 30.0))    # saturated anyway
    assert len(s.drift) == 1 and s.drift[0].at_s == 900.0


@pytest.mark.parametrize("drift, message", [
    ('at_hours = 1\nset = { "personality.gamma" = 0.5 }',
     "a drift sets numbers under levels, objects, events, drives"),
    ('at_hours = 1\nset = { "objects.player.actions.idle.duration_s" = -1 }', "expected a number >= 0"),
    ('at_hours = 1\nset = { "levels.battery.rate_per_minute" = "fast" }', "expected a number"),
    ('set = { "levels.battery.rate_per_minute" = -2 }', "drift[0].at_hours: missing"),
])
def test_a_bad_drift_is_one_line_at_its_block(drift, message):
    text = lab_text().replace("[personality]", f"[[drift]]\n{drift}\n\n[personality]", 1)
    with pytest.raises(ScenarioError) as err:
        parse_scenario(text, "drift.toml")
    assert message in str(err.value) and str(err.value).startswith("drift.toml:")


def test_the_bundled_real_worlds_load_and_say_what_they_are():
    real, drift = load_scenario("lab_real"), load_scenario("lab_drift")
    assert real.imperfect and real.levels[0].reading == Reading(noise=0.3, resolution=0.1, period_s=1.0)
    assert {a.name for a in real.actions if a.variation.failure_probability > 0} == \
        {"go_to_player", "play", "stop", "charge"}
    field = load_scenario("lab_field")
    assert drift.drift[0].at_s == 24 * 3600.0
    numbers = drift.drift[0].numbers
    assert [a.duration_s for a in numbers.actions] == [a.duration_s for a in field.actions]
    assert numbers.levels[0].default_rate_per_s == field.levels[0].default_rate_per_s
    assert numbers.events[0].mean_s == field.events[0].mean_s


def test_maggie_scenario_says_what_a_world_adds_to_the_exact_lab(capsys):
    from maggie_hw.cli import main

    assert main(["scenario", "lab_real"]) == 0
    out = capsys.readouterr().out
    assert "action go_to_player: from far, 30 s ±15% (lognormal), fails by itself 2.0%, its drain ±10% " \
           "from run to run" in out
    assert "action play: from near_off, 5 s, fails by itself 3.0% (shown after 15 s)" in out
    assert "level battery: read by a gauge every 1 s, noise 0.3, in steps of 0.1" in out
    assert main(["scenario", "lab_drift"]) == 0
    assert "from hour 24: 7 numbers change (levels.battery.rate_per_minute," in capsys.readouterr().out
    assert main(["scenario", "lab"]) == 0
    assert "gauge" not in capsys.readouterr().out
