"""Scenario files: the bundled lab as the README's model in brief states it, and clear validation errors."""

import pytest

from maggie_hw.errors import ScenarioError
from maggie_hw.scenario import bundled_scenarios, load_scenario, parse_scenario

from conftest import GLASS, lab_text


def test_bundled_lab_matches_the_design(lab):
    assert bundled_scenarios() == ["lab", "lab_drift", "lab_elsewhere", "lab_field", "lab_real", "lab_wrong"]
    assert [o.name for o in lab.objects] == ["player", "music", "dock"]
    assert lab.inner_states == ("none", "relax", "fun", "survival")
    feasible = {}
    for o in lab.objects:
        for s, sname in enumerate(o.states):
            feasible[(o.name, sname)] = sorted(lab.actions[g].name for g in o.actions
                                               if s in lab.actions[g].from_states)
    assert feasible == {
        ("player", "far"): ["go_to_player"], ("player", "near_off"): ["idle", "play"],
        ("player", "near_on"): ["idle", "stop"], ("music", "listening"): ["dance"],
        ("music", "not_listening"): [], ("dock", "unplugged"): ["charge"],
        ("dock", "plugged"): ["remain"]}
    durations = {a.name: a.duration_s for a in lab.actions}
    assert durations == {"go_to_player": 30, "play": 5, "stop": 5, "idle": 10, "dance": 60,
                         "charge": 30, "remain": 60}
    d = {x.name: x for x in lab.drives}
    assert d["boredom"].growth_per_s * 60 == pytest.approx(4.0) and d["boredom"].saturation == 30
    assert d["calm"].growth_per_s * 60 == pytest.approx(2.0) and d["calm"].satisfaction_s == 600
    assert d["energy"].sensed.gain == 0.4 and d["energy"].saturation == 40
    assert lab.personality.gamma == 0.8 and lab.personality.explore.delta == 10


def test_the_other_bundled_labs_share_the_labs_structure(lab):
    from maggie_hw.scenario.structure import check_same_structure

    for name in ("lab_elsewhere", "lab_field", "lab_wrong", "lab_real", "lab_drift"):
        other = load_scenario(name)
        check_same_structure(lab, other)
        assert other.personality == lab.personality       # the robot's own, not the world's


def test_glass_scenario_loads():
    g = load_scenario(GLASS)
    assert g.name == "glass" and [a.name for a in g.actions][:3] == ["grasp", "fill", "drink"]


def bad(old, new):
    text = lab_text()
    assert old in text
    with pytest.raises(ScenarioError) as err:
        parse_scenario(text.replace(old, new, 1), source="lab-bad.toml")
    return err.value


def test_unknown_state_in_a_transition():
    e = bad('to = "near_off"\ncollateral = { music = "not_listening" }',
            'to = "nearon"\ncollateral = { music = "not_listening" }')
    assert e.key == "objects.player.actions.stop.to"
    assert 'unknown state of object \'player\': "nearon"' in str(e)
    assert "expected one of far, near_off, near_on" in str(e)
    assert str(e).startswith("lab-bad.toml:") and e.line is not None
    assert lab_text().splitlines()[e.line - 1].strip().startswith("to =")


def test_action_on_a_missing_object():
    e = bad('collateral = { player = "far" }', 'collateral = { jukebox = "far" }')
    assert e.key == "objects.dock.actions.charge.collateral.jukebox"
    assert 'unknown object: "jukebox"' in str(e) and "expected one of player, music, dock" in str(e)


def test_negative_rate():
    e = bad("growth_per_minute = 4.0", "growth_per_minute = -4.0")
    assert e.key == "drives.boredom.growth_per_minute"
    assert "expected a number >= 0" in str(e)


def test_unknown_key_and_wrong_type():
    e = bad("duration_s = 60\ncollateral", "duraton_s = 60\ncollateral")
    assert "duraton_s" in e.key and "unknown key" in str(e)
    e = bad("saturation = 30.0", 'saturation = "high"')
    assert e.key == "drives.boredom.saturation" and "expected a finite number" in str(e)


def test_unknown_motivation_and_drive():
    e = bad('motivation = "fun"\nweight = 0.4', 'motivation = "joy"\nweight = 0.4')
    assert "unknown motivation" in str(e) and "joy" in str(e)
    e = bad('satisfies = ["boredom"]', 'satisfies = ["hunger"]')
    assert 'unknown drive: "hunger"' in str(e)


def test_sensed_drive_cannot_be_satisfied_directly():
    e = bad('satisfies = ["calm"]', 'satisfies = ["energy"]')
    assert "sensed" in str(e)


def test_bad_toml_names_the_line(tmp_path):
    p = tmp_path / "broken.toml"
    p.write_text("[scenario]\nname = 'x'\n[wellbeing\n")
    with pytest.raises(ScenarioError) as err:
        load_scenario(p)
    assert str(p) in str(err.value) and err.value.line == 3


def test_missing_file():
    with pytest.raises(ScenarioError, match="no such scenario file"):
        load_scenario("/nonexistent/lab.toml")


def test_digest_changes_with_content(lab):
    other = parse_scenario(lab_text().replace("mean_s = 1200", "mean_s = 1300"))
    assert other.digest != lab.digest
    assert parse_scenario(lab_text()).digest == lab.digest
