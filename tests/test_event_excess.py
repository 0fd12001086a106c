"""The world's surprises found by their statistics: an event seen under one skill far more
often than its law allows there is listed as unexpected, though the event could explain
each one of its moves — over slcan, the boards running a world whose dock trips stop the
music and the robot told the lab; on the lab itself, nothing."""

from __future__ import annotations

import math

import can
import pytest

from maggie_hw.assembly.session import robot_on_bus
from maggie_hw.clock import ScaledClock
from maggie_hw.robot.event_excess import ALPHA, EventExcess, poisson_tail, said
from maggie_hw.scenario import load_scenario

from board_process import slcan_boards
from conftest import lab_text

CYCLES = 6


def dock_stops_the_music(tmp_path) -> str:
    """The lab, but driving to the dock switches the music off (the robot's lab says only
    the CD's end does): a file for the boards' process."""
    text = lab_text().replace('collateral = { player = "far" }\nuntil',
                              'collateral = { player = "far", music = "not_listening" }\nuntil')
    assert 'music = "not_listening" }\nuntil' in text
    path = tmp_path / "dock_stops_the_music.toml"
    path.write_text(text.replace('name = "lab"', 'name = "dock_stops_the_music"', 1))
    return str(path)


def test_the_poisson_tail_by_hand():
    """P(X >= k), X Poisson(mu): P(X >= 1; 1) = 1 - e^-1 = 0.632121; P(X >= 3; 0.5) =
    1 - e^-0.5 (1 + 0.5 + 0.125) = 0.014388; P(X >= 6; 0.01) = e^-0.01 x 0.01^6 / 6! x (1 +
    0.01 / 7 + ...) = 1.3770e-15; P(X >= 2; 3) = 1 - 4 e^-3 = 0.800852."""
    assert poisson_tail(1, 1.0) == pytest.approx(1 - math.exp(-1), rel=1e-12)
    assert poisson_tail(3, 0.5) == pytest.approx(0.014388, rel=1e-4)
    assert poisson_tail(6, 0.01) == pytest.approx(1.3770e-15, rel=1e-4)
    assert poisson_tail(2, 3.0) == pytest.approx(0.800852, rel=1e-5) and poisson_tail(0, 0.0) == 1.0


def test_an_event_every_time_under_one_skill_is_unexpected_and_the_law_is_held_to_its_rate_elsewhere(lab):
    """Worked by hand on the lab's CD (mean 1200 s while the music plays): the music stops
    at the start of each of 4 charges (exposure ~0: 4 of 4, the law allows ~0) — unexpected;
    4 stops in 4 plays of 600 s each (exposure 2400 s, the law allows 2): P = 0.143, none."""
    i = {a.name: a.index for a in lab.actions}
    music, player, dock = (lab.object_index(n) for n in ("music", "player", "dock"))
    listening, off = lab.state_index("music", "listening"), lab.state_index("music", "not_listening")
    on = [lab.objects[o].initial for o in range(len(lab.objects))]
    on[music], on[player], on[dock] = listening, lab.state_index("player", "near_on"), \
        lab.state_index("dock", "unplugged")
    excess = EventExcess(lab)
    t = 0.0
    for _ in range(4):
        after = list(on)
        after[music] = off
        excess.lived(on, i["charge"], t, t + 100.0, [(music, off, t + 1e-3)], after)
        t += 200.0
    found = excess.unexpected()
    assert [(u["object"], u["from"], u["to"], u["during"], u["runs_seen"], u["runs"]) for u in found] == \
        [("music", "listening", "not_listening", "charge", 4, 4)]
    assert found[0]["expected"] == pytest.approx(4 * 1e-3 / 1200) and found[0]["chance"] < ALPHA
    assert said(found[0]).startswith("music listening -> not_listening during charge 4 of 4 times; "
                                     "its event (cd_ends) explains 0.0")
    plays = EventExcess(lab)
    for k in range(4):
        after = list(on)
        after[music] = off
        t = 1000.0 * k
        plays.lived(on, i["remain"], t, t + 600.0, [(music, off, t + 600.0)], after)
    assert plays.unexpected() == []                     # P(X >= 4; 2) = 0.143


def run_cycles(world_file: str | None) -> list[dict]:
    """The robot told the lab, the boards (over slcan, at time scale 100) running
    ``world_file`` (None: the lab): go to the player, play, charge, ``CYCLES`` times; what its
    status would list as unexpected."""
    lab = load_scenario("lab")
    extra = ("--scenario", world_file) if world_file else ()
    with slcan_boards(100, *extra) as (_, channel):
        bus = can.Bus(interface="slcan", channel=channel, bitrate=1_000_000, sleep_after_open=0)
        try:
            with robot_on_bus(lab, bus, ScaledClock(100)) as env:
                env.reset(seed=0)
                for _ in range(CYCLES):
                    for name in ("go_to_player", "play", "charge"):
                        env.step(lab.action_index(name))
                return env.surprises.report()
        finally:
            bus.shutdown()


def test_a_world_whose_dock_trips_stop_the_music_is_seen_by_its_statistics(tmp_path):
    unexpected = run_cycles(dock_stops_the_music(tmp_path))
    stopped = [u for u in unexpected if (u["object"], u["from"], u["to"], u["during"])
               == ("music", "listening", "not_listening", "charge")]
    assert len(stopped) == 1, unexpected
    u = stopped[0]
    assert u["event"] == "cd_ends" and u["runs_seen"] >= CYCLES - 1 and u["expected"] < 0.5
    assert u["count"] >= CYCLES - 1


def test_on_the_lab_itself_nothing_is_unexpected():
    assert run_cycles(None) == []
