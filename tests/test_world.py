"""The simulated lab: action timelines, drives' saturation and satisfaction time, battery,
depletion and the exact integration of the metrics."""

import math

import numpy as np
import pytest

from maggie_hw.errors import InfeasibleActionError
from maggie_hw.scenario import parse_scenario
from maggie_hw.sim.world import World
from maggie_hw.vocabulary import FAILED, SUCCEEDED, PhaseMetrics, secure_time

BOREDOM, CALM, ENERGY = 0, 1, 2


def world(scenario, seed=0):
    return World(scenario, np.random.default_rng(seed))


def names(w):
    return w.scenario.state_names(w.states)


def test_start_state(lab):
    w = world(lab)
    assert names(w) == {"player": "far", "music": "not_listening", "dock": "plugged"}
    assert w.drive_values() == (0.0, 0.0, 0.0) and w.levels == [100.0]


def test_go_to_player_moves_and_unplugs(lab_no_cd_end):
    w = world(lab_no_cd_end)
    r = w.run(lab_no_cd_end.action_index("go_to_player"))
    assert (r.status, r.started_s, r.ended_s) == (SUCCEEDED, 0.0, 30.0)
    assert names(w) == {"player": "near_off", "music": "not_listening", "dock": "unplugged"}
    # 30 s moving at -3 %/min; boredom 4/min, calm 2/min; energy 0.4 * 1.5
    assert w.levels[0] == pytest.approx(98.5)
    assert w.drive_values() == pytest.approx((2.0, 1.0, 0.6))


def test_go_to_player_finds_the_cd_playing(lab_no_cd_end):
    s = lab_no_cd_end
    w = world(s)
    w.states[s.object_index("music")] = s.state_index("music", "listening")
    w.run(s.action_index("go_to_player"))
    assert names(w)["player"] == "near_on"


def test_infeasible_action_is_refused(lab):
    w = world(lab)
    with pytest.raises(InfeasibleActionError, match="play"):
        w.run(lab.action_index("play"))
    assert w.t == 0.0


def test_saturation(lab_no_cd_end):
    s = lab_no_cd_end
    w = world(s)
    remain = s.action_index("remain")
    for _ in range(10):                      # 10 min plugged
        w.run(remain)
    # boredom: 4/min reaches its saturation 30 at 7.5 min; calm: 2/min -> 20; energy 0 (full)
    assert w.drive_values() == pytest.approx((30.0, 20.0, 0.0))
    for _ in range(10):
        w.run(remain)
    assert w.drive_values() == pytest.approx((30.0, 25.0, 0.0))


def test_dance_satisfies_boredom_for_its_satisfaction_time(lab_no_cd_end):
    s = lab_no_cd_end
    w = world(s)
    w.states[s.object_index("music")] = s.state_index("music", "listening")
    w.drives.grown[BOREDOM] = 20.0
    r = w.run(s.action_index("dance"))
    assert r.status == SUCCEEDED and w.t == 60.0
    assert w.drive_values()[BOREDOM] == 0.0
    assert names(w)["dock"] == "unplugged"              # dancing moved the base
    assert w.levels[0] == pytest.approx(97.0)           # 60 s at -3 %/min
    idle_until = 60.0 + 300.0                           # satisfaction time 5 min
    w.advance(idle_until)
    assert w.drive_values()[BOREDOM] == 0.0
    w.advance(idle_until + 90.0)                        # then grows again, 4/min
    assert w.drive_values()[BOREDOM] == pytest.approx(6.0)


def test_dance_fails_when_the_music_stops_and_gives_no_effect(lab):
    s = lab_variant_fast_cd_end()
    w = world(s, seed=1)
    w.states[s.object_index("music")] = s.state_index("music", "listening")
    w._schedule_events()
    w.drives.grown[BOREDOM] = 20.0
    r = w.run(s.action_index("dance"))
    assert r.status == FAILED and "success condition" in r.reason
    assert [e.name for e in r.events] == ["cd_ends"]
    assert w.drive_values()[BOREDOM] == pytest.approx(24.0)   # grew for the 60 s, not satisfied


def lab_variant_fast_cd_end():
    from conftest import lab_variant
    return lab_variant(("mean_s = 1200", "mean_s = 1"))        # ends within the dance: e^-60


def test_stop_satisfies_calm_and_silences_the_music(lab_no_cd_end):
    s = lab_no_cd_end
    w = world(s)
    w.states[:] = [s.state_index("player", "near_on"), s.state_index("music", "listening"),
                   s.state_index("dock", "unplugged")]
    w.drives.grown[CALM] = 15.0
    assert w.run(s.action_index("stop")).status == SUCCEEDED
    assert names(w) == {"player": "near_off", "music": "not_listening", "dock": "unplugged"}
    assert w.drive_values()[CALM] == 0.0
    w.advance(w.t + 600.0)
    assert w.drive_values()[CALM] == 0.0                # 10 min satisfaction time
    w.advance(w.t + 60.0)
    assert w.drive_values()[CALM] == pytest.approx(2.0)


def test_charge_drives_then_stays_until_full(lab_no_cd_end):
    s = lab_no_cd_end
    w = world(s)
    w.states[:] = [s.state_index("player", "near_off"), s.state_index("music", "not_listening"),
                   s.state_index("dock", "unplugged")]
    w.levels[0] = 40.0
    r = w.run(s.action_index("charge"))
    # 30 s driving at -3 %/min: 38.5 %; then +2 %/min to 100: 61.5 / 2 min = 1845 s
    assert r.status == SUCCEEDED
    assert r.ended_s == pytest.approx(30.0 + 1845.0)
    assert names(w) == {"player": "far", "music": "not_listening", "dock": "plugged"}
    assert w.levels[0] == pytest.approx(100.0) and w.drive_values()[ENERGY] == pytest.approx(0.0)


def test_depletion_fails_the_skill_and_rescues_the_robot(lab_no_cd_end):
    s = lab_no_cd_end
    w = world(s)
    w.states[:] = [s.state_index("player", "near_off"), s.state_index("music", "listening"),
                   s.state_index("dock", "unplugged")]
    w.levels[0] = 1.0                                   # 20 s of dancing at -3 %/min
    r = w.run(s.action_index("dance"))
    assert r.status == FAILED and r.reason == "battery depleted"
    assert [e.name for e in r.events] == ["depletion"]
    # depleted at t = 20 s, then 10 min inactive at the dock charging +2 %/min
    assert r.ended_s == pytest.approx(620.0)
    assert w.levels[0] == pytest.approx(20.0)
    assert names(w)["dock"] == "plugged" and names(w)["player"] == "far"
    assert w.metrics.depletions == 1
    # dance gave nothing: boredom grew 4/min for 620 s up to its saturation, calm 2/min
    assert w.drive_values()[:2] == pytest.approx((30.0, 2.0 * 620 / 60))


def test_cd_end_is_exponential_with_its_mean(lab):
    """Mean time to the CD's end over many draws is within sampling error of 1200 s."""
    w = world(lab, seed=3)
    music = lab.object_index("music")
    draws = []
    for _ in range(4000):
        w.states[music] = lab.state_index("music", "listening")
        w.event_due[0] = math.inf
        w.t = 0.0
        w._schedule_events()
        draws.append(w.event_due[0])
    mean, se = np.mean(draws), np.std(draws) / np.sqrt(len(draws))
    assert abs(mean - 1200.0) < 4 * se


def test_secure_time_of_a_linear_piece():
    assert secure_time(20.0, 10.0, 100.0, 12.0) == pytest.approx(80.0)
    assert secure_time(10.0, 14.0, 50.0, 12.0) == pytest.approx(25.0)
    assert secure_time(13.0, 15.0, 7.0, 12.0) == 7.0
    assert secure_time(3.0, 11.0, 7.0, 12.0) == 0.0


def test_metrics_of_a_hand_built_trajectory():
    m = PhaseMetrics()
    m.add_piece(20.0, 10.0, 100.0, 12.0)   # area 1500, secure 80 s
    m.add_piece(10.0, 14.0, 50.0, 12.0)    # area 600, secure 25 s
    assert m.duration_s == 150.0
    assert m.wellbeing_mean == pytest.approx(2100.0 / 150.0)
    assert m.secure_fraction == pytest.approx(105.0 / 150.0)


ONE_DRIVE = """
[scenario]
name = "onedrive"
[wellbeing]
ideal = 20.0
secure = 12.0
[motivations]
activation = 10.0
order = ["fun"]
[drives.boredom]
motivation = "fun"
weight = 0.4
growth_per_minute = 4.0
saturation = 30.0
[objects.chair]
states = ["here"]
[objects.chair.actions.wait]
from = ["here"]
duration_s = 600
"""


def test_world_integrates_wellbeing_exactly():
    """Wb = 20 - 1.6/min * t until boredom saturates at 7.5 min (Wb 8), then flat.

    Over 10 min: area 450 s * (20 + 8) / 2 + 150 s * 8 = 6300 + 1200 = 7500 -> mean 12.5;
    Wb >= 12 until 5 min: 300 s of 600 s.
    """
    w = world(parse_scenario(ONE_DRIVE))
    w.run(0)
    m = w.take_metrics()
    assert m.duration_s == pytest.approx(600.0)
    assert m.wellbeing_mean == pytest.approx(12.5)
    assert m.secure_fraction == pytest.approx(0.5)
    assert w.take_metrics().duration_s == 0.0          # taken: the next phase starts empty
