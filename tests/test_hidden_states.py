"""No state the sensors cannot show: what ``seen_with`` promises, checked on load over
everything the world can do by itself; the robot's wiring insists on the promise; the
emulated boards refuse imperfections they cannot render."""

import pytest

from maggie_hw.assembly.virtual import open_virtual_lab
from maggie_hw.clock import ManualClock
from maggie_hw.errors import ConfigError, ScenarioError
from maggie_hw.scenario import parse_scenario

from conftest import lab_text

PLAY_FIXED = '''to = [{ when = { music = "listening" }, state = "near_on" }, { state = "near_off" }]
collateral = { music = "listening" }
succeeds_if = { music = "listening" }
'''
PLAY_UNFIXED = '''to = "near_on"
collateral = { music = "listening" }
'''


def variant(*replacements, source="lab-variant.toml"):
    text = lab_text()
    for old, new in replacements:
        assert old in text, old
        text = text.replace(old, new)
    return parse_scenario(text, source)


def test_the_cd_that_ends_during_play_is_refused_where_the_lab_promises_it_cannot_hide():
    """The paper's lab as it was: the CD ends during the 5 s play, the play still turns the
    player on — on, with no music, which the robot would see as off."""
    with pytest.raises(ScenarioError) as err:
        variant((PLAY_FIXED, PLAY_UNFIXED))
    e = err.value
    assert e.key == "objects.player.seen_with" and e.line is not None
    assert lab_text().splitlines()[e.line - 1].startswith("seen_with")
    assert ("the world can reach player 'near_on' with music 'not_listening' (play, the event cd_ends "
            "during it): the robot would take it for another state, 'near_on' being seen only with "
            "music 'listening'") in str(e)


def test_a_stop_that_leaves_the_music_on_is_refused():
    with pytest.raises(ScenarioError, match=r"player 'near_off' with music 'listening' \(stop\)"):
        variant(('to = "near_off"\ncollateral = { music = "not_listening" }', 'to = "near_off"'))


def test_a_failure_by_itself_changes_nothing_and_hides_nothing():
    lab = variant((PLAY_FIXED, PLAY_FIXED + "variation = { failure_probability = 0.5, failure_s = 15 }\n"))
    assert lab.actions[lab.action_index("play")].variation.failure_probability == 0.5


def without_wiring(text: str) -> str:
    """``text`` with its [wiring] section cut out (it runs to the [personality] table)."""
    start, end = text.index("[wiring]\n"), text.index("[personality]\n")
    return text[:start] + text[end:]


def test_without_a_promise_nothing_is_checked():
    """A world that says nothing of how its states are told apart is not checked (the glass
    world, say), unless its wiring tells two objects' states by one reading: then it must
    promise them apart (near the player, the music heard or not)."""
    promise = 'seen_with = { near_off = { music = "not_listening" }, near_on = { music = "listening" } }\n'
    text = lab_text().replace(promise, "").replace(PLAY_FIXED, PLAY_UNFIXED)
    lab = parse_scenario(without_wiring(text), "lab-variant.toml")
    assert lab.objects[0].seen_with == () and lab.wiring is None
    with pytest.raises(ScenarioError) as err:
        parse_scenario(text, "lab-variant.toml")
    assert err.value.key == "wiring.objects.player.near_off" and err.value.line is not None
    assert ("no readings show player 'near_off' { at = \"player\", sound = \"quiet\" } with music "
            "'listening' { sound = \"heard\" } (the sound): the scenario must promise they never meet, "
            "[objects.player] seen_with = { near_off = { music = \"not_listening\" } }") in str(err.value)


@pytest.mark.parametrize("promise, message", [
    ("seen_with = { near_on = { player = \"far\" } }", "by another object's state"),
    ("seen_with = { nearon = { music = \"listening\" } }", 'unknown state of object \'player\': "nearon"'),
    ("seen_with = { near_on = { radio = \"on\" } }", 'unknown object: "radio"'),
])
def test_a_bad_promise_is_one_line(promise, message):
    with pytest.raises(ScenarioError, match=message):
        variant(('seen_with = { near_off = { music = "not_listening" }, near_on = { music = "listening" } }',
                 promise))


@pytest.mark.parametrize("key, value, message", [
    ("objects.player.actions.idle", "variation = { law = \"normal\" }", "expected one of lognormal, uniform"),
    ("objects.player.actions.idle", "variation = { law = \"uniform\", spread = 0.6 }",
     "expected a number <= 0.57735"),
    ("objects.player.actions.idle", "variation = { failure_probability = 1.0 }", "expected a number <= 0.99"),
    ("objects.player.actions.idle", "variation = { tries = 2 }", "unknown key"),
    ("levels.battery", "reading = { noise = -0.1 }", "expected a number >= 0"),
    ("levels.battery", "reading = { period_s = 0.001 }", "expected a number >= 0.05"),
    ("levels.battery", "fade_per_cycle = 0.7", "expected a number <= 0.5"),
])
def test_bad_imperfections_are_one_line(key, value, message):
    header = f"[{key}]\n"
    text = lab_text()
    assert header in text
    with pytest.raises(ScenarioError, match=message) as err:
        parse_scenario(text.replace(header, header + value + "\n"), "bad.toml")
    assert err.value.line is not None


@pytest.mark.parametrize("replacement, message", [
    (("[objects.player.actions.idle]\n", "[objects.player.actions.idle]\nvariation = { spread = 0.1 }\n"),
     "'idle' is a wait, the robot's own timer"),
    ((PLAY_FIXED, PLAY_FIXED + "variation = { spread = 0.1 }\n"),
     "'play' lasts the robot's own time for hearing the music change"),
    ((PLAY_FIXED, PLAY_FIXED + "variation = { failure_probability = 0.1 }\n"),
     "variation.failure_s must be 15"),
])
def test_the_boards_refuse_what_they_cannot_render(replacement, message):
    world = variant(replacement)
    with pytest.raises(ConfigError, match=message), open_virtual_lab(world, ManualClock(), 0):
        pass
