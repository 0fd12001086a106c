"""The wiring as data: a scenario's ``[wiring]`` ties its world to the robot's boards — places
and IR codes as numbers on the wire, a skill per action, the readings that show each state —
checked on load, one line per mistake, and any wired world runs on the boards: the emulated
ones in lockstep, a time-scaled ``maggied``, and boards in another process over slcan."""

import json
import signal
import sqlite3
from pathlib import Path

import can
import pytest

from maggie_hw.assembly.session import robot_on_bus
from maggie_hw.clock import ScaledClock
from maggie_hw.codec import load_database
from maggie_hw.errors import ConfigError, ScenarioError
from maggie_hw.loop.experiment import run_protocol
from maggie_hw.runs.many import simulate
from maggie_hw.runs.registry import policy_factory
from maggie_hw.scenario import load_scenario, parse_scenario
from maggie_hw.scenario.wiring_model import CODE_NUMBERS, PLACE_NUMBERS
from maggie_hw.vocabulary import SUCCEEDED
from maggie_hw.wiring import Readings, Wiring, check_boards

from board_process import slcan_boards
from conftest import lab_text, manual_lab
from service_helpers import run_to_end, write_config

LIVING_ROOM = Path(__file__).parent.parent / "docs" / "examples" / "living_room.toml"


def wired_lab(*replacements):
    text = lab_text()
    for old, new in replacements:
        assert old in text, old
        text = text.replace(old, new, 1)
    return parse_scenario(text, "wired.toml")


# -- one line per mistake -------------------------------------------------------------------
@pytest.mark.parametrize("old, new, key, message", [
    ('go_to_player = { go_to = "player" }', 'go_to_player = { go_to = "kitchen" }',
     "wiring.actions.go_to_player.go_to", 'unknown place (of wiring.places): "kitchen" (expected one of '
     "player, dock)"),
    ('near_on = { at = "player", sound = "heard" }', 'near_on = { at = "player" }',
     "wiring.objects.player.near_on", "the boards cannot tell player 'near_off' { at = \"player\", sound = "
     "\"quiet\" } from 'near_on' { at = \"player\" }: some readings show both"),
    ("play = 1\n", "play = 300\n", "wiring.codes.play",
     "expected the code's number on the wire, a whole number 1-255 (IR_Send.Code carries no other), got 300"),
    ("dock = 2\n", "dock = 1\n", "wiring.places.dock",
     "places 'player' and 'dock' have one number, 1: the boards could not tell them apart"),
    ('stop = { ir = "stop", sound_after = "quiet" }', 'stop = { ir = "play", sound_after = "quiet" }',
     "wiring.actions.stop", "actions 'play' and 'stop' both send the IR code 'play'"),
    ('go_to_player = { go_to = "player" }', 'go_to_player = { go_to = "dock" }', "wiring.actions.charge",
     "actions 'go_to_player' and 'charge' both send the base to 'dock'"),
    ('charge = { charge = "dock" }', 'charge = { go_to = "dock" }', "wiring.actions.charge",
     "the base goes to 'dock', but dock 'plugged' after it is seen { contact = true }: expected "
     'at = "dock" there'),
    ('idle = { wait = true }', 'idle = { wait = true, dance = true }', "wiring.actions.idle",
     "expected exactly one skill of go_to, charge, dance, ir, wait"),
    ('far = { away_from = "player" }', 'far = { away_from = "player", sound = "loud" }',
     "wiring.objects.player.far.sound", 'expected "heard" or "quiet", got "loud"'),
    ("[wiring.objects.dock]\n", "[wiring.objects.sofa]\n", "wiring.objects.sofa",
     'unknown object: "sofa"'),
])
def test_each_wiring_mistake_is_one_line_at_its_key(old, new, key, message):
    with pytest.raises(ScenarioError) as err:
        wired_lab((old, new))
    e = err.value
    assert e.key == key and message in str(e), str(e)
    assert e.line is not None and len(str(e).splitlines()) == 1


def test_what_a_wiring_leaves_unsaid_simulates_and_is_refused_on_the_boards_at_its_line(capsys):
    """An action with no skill, an object with no readings (the lab with a lamp added, to
    simulate): it loads and simulates; the robot refuses it with the loader's own line."""
    lamp = '\n[objects.lamp]\nstates = ["off", "on"]\n[objects.lamp.actions.switch_on]\nfrom = ["off"]\n' \
           'duration_s = 10\nto = "on"\n'
    world = parse_scenario(lab_text().replace("remain = { wait = true }\n", "", 1) + lamp, "wired.toml")
    assert len(world.wiring.gaps) == 2
    assert simulate(world, "oql", 0, hours={"explore": 0.1, "exploit": 0.0}).phases["explore"].decisions > 3
    with pytest.raises(ConfigError) as err:
        Wiring(world)
    said = str(err.value)
    assert len(said.splitlines()) == 1
    line = next(n for n, t in enumerate(lab_text().splitlines(), 1) if t == "[wiring]")
    assert said.startswith(f"wired.toml:{line}: wiring.objects: missing 'lamp': how the boards tell its "
                           "states (off, on), e.g. [wiring.objects.lamp] off = { ... } (and 1 more): the "
                           "robot cannot run scenario 'lab' on its boards")
    line = next(n for n, t in enumerate(lab_text().splitlines(), 1) if t.startswith("[wiring.actions]"))
    assert world.wiring.gaps[1] == (
        f"wired.toml:{line}: wiring.actions: no skill for action(s) remain, switch_on (expected e.g. "
        "remain = { wait = true }; skills: go_to, charge, dance, ir, wait)")


def test_the_loaders_numbers_are_the_ranges_the_dbc_carries():
    """The loader refuses a place or a code the wire cannot carry: its bounds are the DBC's."""
    db = load_database()
    signal_of = {(m.name, s.name): s for m in db.messages for s in m.signals}
    for name, signal_name, bounds in (("BASE_Command", "Target", PLACE_NUMBERS),
                                      ("BASE_Status", "Location", PLACE_NUMBERS),
                                      ("IR_Send", "Code", CODE_NUMBERS)):
        s = signal_of[(name, signal_name)]
        assert not s.choices, f"{name}.{signal_name}: the names are the wiring's, not the DBC's"
        assert s.maximum == bounds[1] and s.minimum <= bounds[0], (name, signal_name)
    assert signal_of[("IR_Send", "Code")].minimum == CODE_NUMBERS[0]


def test_a_world_without_wiring_simulates_and_is_refused_on_the_boards_naming_what_it_lacks():
    glass = load_scenario(Path(__file__).parent / "scenarios" / "glass.toml")
    assert glass.wiring is None
    assert simulate(glass, "oql", 0, hours={"explore": 0.2, "exploit": 0.0}).phases["explore"].decisions > 5
    with pytest.raises(ConfigError) as err:
        Wiring(glass)
    said = str(err.value)
    assert "has no [wiring] section" in said
    assert "wiring.places, wiring.actions (a skill for grasp, fill" in said
    assert "wiring.objects (the readings that show each state of glass" in said


def test_boards_wired_otherwise_than_the_robot_are_refused(lab, tmp_path, capsys):
    """A world whose boards number the dock 3 under a robot told the lab's dock is 2 would
    send the robot's go-tos elsewhere: refused, before anything runs, in one line."""
    other = tmp_path / "renumbered.toml"
    other.write_text(lab_text().replace("dock = 2\n", "dock = 3\n", 1))
    with pytest.raises(ConfigError, match=r"wired otherwise than the robot's 'lab' \(their \[wiring\] "
                                          r"differs in places, skills\)"):
        check_boards(load_scenario(other), lab)
    from maggie_hw.cli import main
    assert main(["run", "--scenario", str(other), "--prior", "lab", "--lockstep", "--hours", "0.01"]) == 2
    err = capsys.readouterr().err.strip()
    assert "wired otherwise" in err and len(err.splitlines()) == 1


# -- the readings, both ways (worked by hand from lab.toml's [wiring]) ---------------------
def test_the_labs_readings_show_its_states_and_its_states_give_its_readings(lab):
    w = Wiring(lab)
    player, music, dock = (lab.object_index(n) for n in ("player", "music", "dock"))
    near_on, far = lab.state_index("player", "near_on"), lab.state_index("player", "far")
    listening, quiet = lab.state_index("music", "listening"), lab.state_index("music", "not_listening")
    plugged, unplugged = lab.state_index("dock", "plugged"), lab.state_index("dock", "unplugged")
    # the base at place 1 (the player), music heard, no contact
    assert w.seen(Readings(location=1, heard=True, contact=False)) == [
        (player, near_on), (music, listening), (dock, unplugged)]
    # elsewhere and quiet, on the charger
    assert w.seen(Readings(location=0, heard=False, contact=True)) == [
        (player, far), (music, quiet), (dock, plugged)]
    # a world at the player with the music on reads place 1 and the sound heard
    assert w.readings((near_on, listening, unplugged)) == Readings(location=1, heard=True, contact=False)
    # plugged and far from the player: the charge's place, 2, and the contact
    assert w.readings((far, quiet, plugged)) == Readings(location=2, heard=False, contact=True)
    # in the middle of a stop the music is off and the player not yet: the music is what is heard
    assert w.readings((near_on, quiet, unplugged)).heard is False


# -- the docs' world of one's own on the boards -------------------------------------------
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_docs_living_room_makes_the_same_decisions_over_can_as_in_the_simulator(seed):
    room = load_scenario(LIVING_ROOM)
    hours = {"explore": 0.4, "exploit": 0.2}
    sim_steps, can_steps = [], []
    simulate(room, "oql", seed, hours=hours, on_step=sim_steps.append)
    with manual_lab(room, seed, scale=100.0) as (env, hw):
        run_protocol(room, policy_factory("oql"), seed, env, hours=hours, on_step=can_steps.append)
    assert len(can_steps) == len(sim_steps) >= 20
    for s, c in zip(sim_steps, can_steps):
        assert (c.decision.action, c.status) == (s.decision.action, s.status)
        assert c.after.states == s.after.states
        assert c.after.time_s == pytest.approx(s.after.time_s, abs=1e-6)
    ran = {room.actions[s.decision.action].name for s in can_steps if s.status == SUCCEEDED}
    assert {"go_to_window", "go_to_sofa", "switch_on"} <= ran       # its own places and code


def test_the_docs_living_room_runs_on_a_time_scaled_maggied(tmp_path):
    """Its state says its world, its decision log its own actions, each a skill that ended
    as a skill does (none refused for want of a board or a wiring)."""
    config = write_config(tmp_path, scenario=f'"{LIVING_ROOM}"')
    done = run_to_end(config, "--hours", "0.2")
    assert done.returncode == 0, done.stderr
    header = json.loads((tmp_path / "state" / "journal.jsonl").read_text().splitlines()[0].split(" ", 1)[1])
    assert header["scenario"] == "living_room"
    with sqlite3.connect(tmp_path / "state" / "decisions.sqlite") as db:
        steps = db.execute("SELECT action, status FROM steps").fetchall()
    room = load_scenario(LIVING_ROOM)
    assert len(steps) >= 5 and {a for a, _ in steps} <= {a.name for a in room.actions}
    assert sum(status == SUCCEEDED for _, status in steps) > len(steps) / 2


# -- six places of a fresh world, over slcan to boards in another process ------------------
def six_places(tmp_path: Path) -> Path:
    """A world of five spots and a charger: one drive each spot's look satisfies."""
    spots = [f"spot{i}" for i in range(1, 6)]
    lines = ['[scenario]\nname = "six_places"\n', "[wellbeing]\nideal = 10.0\nsecure = 6.0\n",
             '[motivations]\nactivation = 10.0\norder = ["wonder", "survival"]\n',
             '[drives.curiosity]\nmotivation = "wonder"\nweight = 0.6\ngrowth_per_minute = 3.0\n'
             "saturation = 30.0\nsatisfaction_s = 120\n",
             '[drives.energy]\nmotivation = "survival"\nweight = 0.4\nsaturation = 40.0\n'
             'sensed = { level = "battery", gain = 0.4, reference = 100.0 }\n',
             "[levels.battery]\ninitial = 100.0\nmin = 0.0\nmax = 100.0\nrate_per_minute = -1.0\n"
             'rates = [{ when = { dock = "plugged" }, rate_per_minute = 4.0 }]\n']
    for s in spots:
        others = ", ".join(f'{o} = "far"' for o in spots if o != s)
        lines.append(f'[objects.{s}]\nstates = ["far", "near"]\n'
                     + (f"seen_with = {{ near = {{ {others} }} }}\n"))
        lines.append(f'[objects.{s}.actions.go_to_{s}]\nfrom = ["far"]\nduration_s = 10\nto = "near"\n'
                     f'collateral = {{ {others}, dock = "unplugged" }}\n')
        lines.append(f'[objects.{s}.actions.look_{s}]\nfrom = ["near"]\nduration_s = 5\n'
                     'satisfies = ["curiosity"]\n')
    far_all = ", ".join(f'{s} = "far"' for s in spots)
    lines.append('[objects.dock]\nstates = ["unplugged", "plugged"]\ninitial = "plugged"\n')
    lines.append('[objects.dock.actions.charge]\nfrom = ["unplugged"]\nduration_s = 10\nto = "plugged"\n'
                 f'collateral = {{ {far_all} }}\nuntil = {{ level = "battery", at_least = 100.0 }}\n')
    lines.append('[objects.dock.actions.remain]\nfrom = ["plugged"]\nduration_s = 20\n')
    lines.append('[wiring]\nbattery = "battery"\n')
    lines.append("[wiring.places]\n" + "".join(f"{s} = {30 + i}\n" for i, s in enumerate(spots))
                 + "charger = 250\n")
    skills = "".join(f'go_to_{s} = {{ go_to = "{s}" }}\nlook_{s} = {{ wait = true }}\n' for s in spots)
    lines.append(f'[wiring.actions]\n{skills}charge = {{ charge = "charger" }}\nremain = {{ wait = true }}\n')
    for s in spots:
        lines.append(f'[wiring.objects.{s}]\nfar = {{ away_from = "{s}" }}\nnear = {{ at = "{s}" }}\n')
    lines.append("[wiring.objects.dock]\nunplugged = { contact = false }\nplugged = { contact = true }\n")
    path = tmp_path / "six_places.toml"
    path.write_text("\n".join(lines))
    return path


def test_a_fresh_world_of_six_places_runs_over_slcan(tmp_path):
    """Each of its five spots and then its charger, driven to through boards in another
    process (``hardware-sim --slcan`` taking its places from the same file): each go-to
    succeeds, the robot sees itself at that spot and nowhere else, the charge ends plugged."""
    path = six_places(tmp_path)
    world = load_scenario(path)
    assert len(world.wiring.places) == 6
    with slcan_boards(100, "--scenario", str(path)) as (proc, channel):
        bus = can.Bus(interface="slcan", channel=channel, bitrate=1_000_000, sleep_after_open=0)
        try:
            with robot_on_bus(world, bus, ScaledClock(100)) as env:
                env.reset(seed=0)
                for i in range(1, 6):
                    _, _, _, _, info = env.step(world.action_index(f"go_to_spot{i}"))
                    assert info["status"] == SUCCEEDED, info
                    states = env.observation().states
                    near = [o.name for o, s in zip(world.objects, states) if o.states[s] == "near"]
                    assert near == [f"spot{i}"]
                    assert env.perception.location == 29 + i
                _, _, _, _, info = env.step(world.action_index("charge"))
                assert info["status"] == SUCCEEDED, info
                assert env.perception.location == 250 and env.perception.plugged
        finally:
            bus.shutdown()
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=30) == 0                  # it stops cleanly when told
