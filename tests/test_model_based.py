"""The model-based learner: its estimator (numbers worked by hand), its planning state, its
planner, and the policy end to end on the simulator."""

import json
import math

import numpy as np
import pytest

from maggie_hw.cli import main
from maggie_hw.decision.abstraction import StateAbstraction
from maggie_hw.decision.observation import Experience, Observation
from maggie_hw.errors import ConfigError, ScenarioError
from maggie_hw.planning.estimates import map_rate
from maggie_hw.planning.estimator import Estimator
from maggie_hw.planning.planner import SimPlanner, moved, try_plan
from maggie_hw.runs.many import simulate
from maggie_hw.scenario import load_scenario, parse_scenario
from maggie_hw.scenario.model import ModelBasedPersonality
from maggie_hw.scenario.structure import check_same_structure

from conftest import GLASS, lab_text, lab_variant

BOREDOM, CALM, ENERGY = 0, 1, 2
FAR_OFF_PLUGGED = (0, 1, 1)
NEAR_OFF_UNPLUGGED = (1, 1, 0)


def obs(t, states, drives=(0.0, 0.0, 0.0), battery=100.0):
    return Observation(states, drives, t, (battery,))


def rec(lab, action, t0, t1, s0, s1, d0=(0.0, 0.0, 0.0), d1=(0.0, 0.0, 0.0), b0=100.0, b1=100.0,
        status="succeeded", depleted=False):
    return Experience(lab.action_index(action), obs(t0, s0, d0, b0), obs(t1, s1, d1, b1), status, depleted)


def by_key(lab, records, strength=2.0):
    est = Estimator(lab, strength).fit(records)
    return est.by_key(), est.scenario


# -- the estimator, by hand ---------------------------------------------------------------------
def test_durations_and_an_action_rate_combine_with_the_prior(lab):
    # two go-to's of 40 s, each from 100 % to 98 %: -3 %/min
    records = [rec(lab, "go_to_player", 0, 40, FAR_OFF_PLUGGED, NEAR_OFF_UNPLUGGED, b0=100.0, b1=98.0),
               rec(lab, "go_to_player", 100, 140, FAR_OFF_PLUGGED, NEAR_OFF_UNPLUGGED, b0=100.0, b1=98.0)]
    est, scenario = by_key(lab, records)
    d = est["objects.player.actions.go_to_player.duration_s"]
    # the prior's 30 s counts as 2 observations: (2 x 30 + 40 + 40) / 4 = 35
    assert (d.prior, d.measured, d.count, d.value) == (30.0, 40.0, 2, 35.0)
    assert d.ci == (35.0, 35.0)             # the interval of the very estimate: no spread
    r = est["objects.player.actions.go_to_player.level_rates.battery"]
    assert r.measured == pytest.approx(-3.0) and r.count == 2
    go = scenario.actions[lab.action_index("go_to_player")]
    assert go.duration_s == 35.0 and go.level_rates[0][1] == pytest.approx(-3.0 / 60)



def test_by_default_one_measurement_outweighs_the_prior(lab):
    # the shipped prior_strength is 0.25: one dance of 90 s against the file's 60 s gives
    # (0.25 x 60 + 90) / 1.25 = 84; four give (0.25 x 60 + 4 x 90) / 4.25 = 88.2...
    assert lab.personality.model_based.prior_strength == 0.25
    dance = [rec(lab, "dance", 100 * k, 100 * k + 90, (2, 0, 0), (2, 0, 0)) for k in range(4)]
    one = Estimator(lab).fit(dance[:1]).by_key()["objects.music.actions.dance.duration_s"]
    four = Estimator(lab).fit(dance).by_key()["objects.music.actions.dance.duration_s"]
    assert (one.prior, one.count, one.value) == (60.0, 1, pytest.approx(84.0))
    assert four.value == pytest.approx(375.0 / 4.25)

def test_a_level_rule_is_measured_under_its_states_only(lab):
    # idle near the player, unplugged: the default rate; 10 s from 90 % to 89.75 %: -1.5 %/min
    idle = rec(lab, "idle", 0, 10, NEAR_OFF_UNPLUGGED, NEAR_OFF_UNPLUGGED, b0=90.0, b1=89.75)
    # remain at the dock at 100 %: held at the bound, shows no rate
    full = rec(lab, "remain", 10, 70, FAR_OFF_PLUGGED, FAR_OFF_PLUGGED, b0=100.0, b1=100.0)
    # remain below full: the plugged rule, 60 s from 50 % to 52 %: +2 %/min
    charging = rec(lab, "remain", 70, 130, FAR_OFF_PLUGGED, FAR_OFF_PLUGGED, b0=50.0, b1=52.0)
    est, _ = by_key(lab, [idle, full, charging])
    assert est["levels.battery.rate_per_minute"].measured == pytest.approx(-1.5)
    assert est["levels.battery.rate_per_minute"].count == 1
    assert est["levels.battery.rates[0].rate_per_minute"].measured == pytest.approx(2.0)
    assert est["levels.battery.rates[0].rate_per_minute"].count == 1


def test_drive_growth_saturation_and_satisfaction_time(lab):
    s = NEAR_OFF_UNPLUGGED
    records = [
        # boredom and calm both grow 3/min
        rec(lab, "idle", 0, 10, s, s, d0=(5.0, 1.0, 0.0), d1=(5.5, 1.5, 0.0)),
        # calm stays where it is: saturated at 25
        rec(lab, "idle", 10, 20, s, s, d0=(28.0, 25.0, 0.0), d1=(28.5, 25.0, 0.0)),
        # a dance satisfies boredom at t = 80; 400 s later boredom is 6: it grew 6 / (3/60) = 120 s
        rec(lab, "dance", 20, 80, (2, 0, 0), (2, 0, 0), d0=(29.0, 1.0, 0.0), d1=(0.0, 2.0, 0.0)),
        rec(lab, "idle", 470, 480, (2, 0, 0), (2, 0, 0), d0=(5.5, 1.0, 0.0), d1=(6.0, 1.5, 0.0)),
    ]
    est, _ = by_key(lab, records, strength=1e-9)
    assert est["drives.boredom.growth_per_minute"].measured == pytest.approx(3.0)
    assert est["drives.calm.saturation"].measured == 25.0 and est["drives.calm.saturation"].count == 1
    assert est["drives.boredom.satisfaction_s"].measured == pytest.approx(400.0 - 120.0)


def test_an_event_mean_from_interval_censored_exposures():
    # seen in 3 of 10 exposures of 60 s: the MLE solves sum tau e^-l tau / (1 - e^-l tau) = 7 x 60
    lam = map_rate([60.0] * 3, [60.0] * 7, 1.0, 0.0)
    assert lam == pytest.approx(-math.log(0.7) / 60.0, rel=1e-9)          # P(no event) = 7 / 10
    # with a Gamma(n0 + 1, n0 x prior mean) prior and nothing seen, the prior's rate
    assert map_rate([], [], 3.0, 2.0 * 1200.0) == pytest.approx(1 / 1200.0, rel=1e-9)


def test_an_event_is_timed_where_its_change_was_seen_and_its_exposure_runs_on(lab):
    """A CD that ended 10 s into a 60 s dance counted a whole step's exposure, bracketed;
    with the changes seen (``moves``), it is an exact event after its own exposure, and the
    exposure runs on between records that follow one another (the robot's own time between
    two skills is exposure too). By hand, the lab's CD (music listening):

      idle 0..10 near_on, listening           censored after 10 s
      dance 10..70, the CD ends at 20         exact, after 10 s
      play 70..75: the music starts at 70     censored after 5 s
      (1 s between two skills, still playing)
      stop 76..81: its collateral ends it     censored at 76, after 75..76: 1 s; no event

    so 1 event in 10 + 10 + 5 + 1 = 26 s of exposure; the stop's own ending is no event."""
    P, M = 0, 1                             # objects: player, music (and the dock)
    NEAR_ON, NEAR_OFF, LISTENING, QUIET, UNPLUGGED = 2, 1, 0, 1, 0
    s_on = (NEAR_ON, LISTENING, UNPLUGGED)
    s_off = (NEAR_OFF, QUIET, UNPLUGGED)
    records = [
        Experience(lab.action_index("idle"), obs(0, s_on), obs(10, s_on), "succeeded", False, moves=()),
        Experience(lab.action_index("dance"), obs(10, s_on), obs(70, s_off), "failed", False, follows=True,
                   moves=((M, QUIET, 20.0), (P, NEAR_OFF, 20.0))),
        Experience(lab.action_index("play"), obs(70, s_off), obs(75, s_on), "succeeded", False, follows=True,
                   moves=((M, LISTENING, 70.0), (P, NEAR_ON, 70.0))),
        Experience(lab.action_index("stop"), obs(76, s_on), obs(81, s_off), "succeeded", False, follows=True,
                   moves=((M, QUIET, 76.0), (P, NEAR_OFF, 76.0))),
    ]
    est = Estimator(lab, strength=0.0, horizon_h=0.0, memory_h=0.0)
    for r in records:
        est.add(r)
    assert est._exact[0] == [(20.0, 10.0)] and not est._hits.get(0)
    assert est._misses[0] == [(10.0, 10.0), (75.0, 5.0), (76.0, 1.0)]
    mean = est.estimates().by_key()["events[0].mean_s"]
    assert mean.measured == pytest.approx(26.0) and "1 seen in 26 s of exposure, 1 of them when" in mean.note
    # the same records without their changes: bracketed by the decision points, as before
    blind = Estimator(lab, strength=0.0, horizon_h=0.0, memory_h=0.0)
    for r in records:
        blind.add(Experience(r.action, r.before, r.after, r.status, r.depleted, follows=r.follows))
    assert blind._hits[0] == [(70.0, 60.0)] and not blind._exact.get(0)


def test_an_exact_event_rate_is_the_events_over_the_exposure():
    # 4 seen in 1000 s: 4 / 1000; with a Gamma(shape 3, rate 2400) prior: (4 + 2) / (1000 + 2400)
    assert map_rate([], [600.0], 1.0, 0.0, [100.0] * 4) == pytest.approx(4 / 1000.0)
    assert map_rate([], [600.0], 3.0, 2400.0, [100.0] * 4) == pytest.approx(6 / 3400.0)


def test_a_charge_shows_its_timed_part_and_the_charging_rate(lab):
    # charges from 3 levels: total = 30 s (1 - (-3)/2) + (100 - L0) / (2/60): 75 + 30 x gain
    records = [rec(lab, "charge", 0, 75 + 30 * (100 - b0), NEAR_OFF_UNPLUGGED, FAR_OFF_PLUGGED, b0=b0)
               for b0 in (90.0, 80.0, 60.0)]
    est, _ = by_key(lab, records, strength=1e-9)
    assert est["levels.battery.rates[0].rate_per_minute"].measured == pytest.approx(2.0)
    assert est["objects.dock.actions.charge.duration_s"].measured == pytest.approx(30.0)
    assert "kept" in est["objects.dock.actions.charge.level_rates.battery"].note


def test_the_estimator_recovers_another_labs_numbers(lab):
    world = load_scenario("lab_elsewhere")
    steps = []
    simulate(world, "random", 0, hours={"explore": 6.0, "exploit": 0.0}, on_step=steps.append)
    records = [Experience(s.decision.action, s.before, s.after, s.status, bool(s.info.get("depleted")))
               for s in steps if s.status in ("succeeded", "failed")]
    est, _ = by_key(lab, records, strength=0.0)
    truth, _ = by_key(world, [])
    for key in ("levels.battery.rate_per_minute", "objects.music.actions.dance.duration_s",
                "objects.music.actions.dance.level_rates.battery", "drives.calm.growth_per_minute",
                "levels.battery.rates[0].rate_per_minute", "events[0].mean_s"):
        e = est[key]
        assert e.ci is not None and e.ci[0] - 1e-9 <= truth[key].prior <= e.ci[1] + 1e-9, (key, e)


def test_estimates_move_only_past_the_tolerance():
    assert not moved({"a": (100.0, None), "b": (-2.0, None)}, {"a": (95.0, None), "b": (-2.1, None)}, 0.1)
    assert moved({"a": (100.0, None)}, {"a": (80.0, None)}, 0.1) and moved({"a": (1.0, None)}, {}, 0.1)
    # beyond the tolerance, but within the interval the old estimate had: not moved
    assert not moved({"a": (100.0, None)}, {"a": (80.0, (50.0, 110.0))}, 0.1)
    assert moved({"a": (100.0, None)}, {"a": (80.0, (70.0, 90.0))}, 0.1)
    # a probability from 0 to 0.005 is not a change a plan notices; to 0.05 it is
    key = "x.variation.failure_probability"
    assert not moved({key: (0.005, None)}, {key: (0.0, None)}, 0.1)
    assert moved({key: (0.05, None)}, {key: (0.0, None)}, 0.1)


# -- the planning state and the planner ----------------------------------------------------------
def test_planning_state_bins(lab):
    ab = StateAbstraction(lab, level_bins=10)
    # 12 object combinations x 5 boredom x 5 calm bins x 11 battery bins
    assert ab.size == 12 * 5 * 5 * 11
    k = ab.key(obs(0, (2, 0, 0), (12.0, 4.0, 0.0), 73.0))
    assert ab.describe(k) == {"player": "near_on", "music": "listening", "dock": "unplugged",
                              "boredom": "bin 3", "calm": "bin 1", "battery": "bin 7"}
    assert ab.describe(ab.key(obs(0, (0, 1, 1), battery=100.0)))["battery"] == "bin 10"


def test_a_plan_for_the_lab_keeps_it_secure(lab):
    planner = SimPlanner(lab, np.random.SeedSequence(0))
    q, checked = planner.values_for(lab)
    secure = try_plan(lab, planner.abstraction, q, 6.0, [np.random.SeedSequence([99, k]) for k in range(3)])
    assert checked >= 0.97 and secure >= 0.97


# -- the policy -------------------------------------------------------------------------------
def test_model_based_on_the_lab_is_reproducible_and_secure(lab):
    hours = {"explore": 1.0, "exploit": 1.0}
    steps = []
    a = simulate(lab, "model-based", 4, hours=hours, on_step=steps.append)
    b = simulate(lab, "model-based", 4, hours=hours)
    assert {p: m.as_dict() for p, m in a.phases.items()} == {p: m.as_dict() for p, m in b.phases.items()}
    assert a.phases["exploit"].secure_fraction >= 0.95 and a.phases["explore"].depletions == 0
    # exploring, every action was tried at least twice, each the first times when feasible
    tried = {lab.actions[s.decision.action].name for s in steps if s.phase == "explore"}
    assert tried == {a.name for a in lab.actions}


def test_a_prior_must_have_the_worlds_structure(lab, glass):
    check_same_structure(lab, load_scenario("lab_wrong"))
    with pytest.raises(ConfigError, match="objects differ"):
        check_same_structure(lab, glass)
    dock_anywhere = lab_variant(('from = ["unplugged"]\nduration_s = 30',
                                 'from = ["unplugged", "plugged"]\nduration_s = 30'))
    with pytest.raises(ConfigError, match="actions differ"):
        check_same_structure(lab, dock_anywhere)


def test_model_based_personality_is_validated():
    text = lab_text()
    good = parse_scenario(text + "\n[personality.model_based]\nreplan_every = 5\nhalf_lives_h = [0.1]\n")
    assert good.personality.model_based.replan_every == 5
    assert good.personality.model_based.half_lives_h == (0.1,)
    with pytest.raises(ScenarioError, match=r"personality.model_based.half_lives_h: expected a number > 0"):
        parse_scenario(text + "\n[personality.model_based]\nhalf_lives_h = [0.1, -1]\n")
    with pytest.raises(ScenarioError, match="unknown key"):
        parse_scenario(text + "\n[personality.model_based]\nreplan = 5\n")


def test_the_lab_file_documents_every_model_based_key_with_its_default():
    """lab.toml carries the block commented out; uncommented, it loads to the defaults."""
    lines, block = [], False
    for line in lab_text().splitlines():
        if line.startswith("# [personality.model_based]"):
            block, line = True, line[2:]
        elif block and line.startswith("# ") and "=" in line:
            line = line[2:]
        lines.append(line)
    assert block
    documented = parse_scenario("\n".join(lines)).personality.model_based
    assert documented == ModelBasedPersonality()
    keys = {ln.split("=")[0].strip() for ln in lines if "=" in ln and not ln.startswith("#")}
    assert set(ModelBasedPersonality.__dataclass_fields__) <= keys


def test_cli_model_based_json_prior_and_curve(capsys, tmp_path):
    assert main(["simulate", "--policy", "model-based", "--seeds", "1", "--hours", "0.3", "--json",
                 "--quiet", "--prior", "lab_wrong"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["prior"] == "lab_wrong" and out["results"][0]["policy"] == "model-based"
    png = tmp_path / "curve.png"
    assert main(["simulate", "--curve", "--curve-hours", "0.2,0.4", "--exploit-hours", "0.2",
                 "--seeds", "2", "--policy", "oql", "--json", "--quiet", "--plot", str(png)]) == 0
    curve = json.loads(capsys.readouterr().out)
    (c,) = curve["curves"]
    assert [p["explore_hours"] for p in c["points"]] == [0.2, 0.4] and curve["exploit_hours"] == 0.2
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert main(["simulate", "--prior", str(GLASS), "--quiet"]) == 2
    assert "does not have the structure" in capsys.readouterr().err


def test_the_plan_in_use_competes_with_a_new_one_and_is_kept_when_nothing_beats_it(lab):
    """A new plan replaces the one in use only if it holds more secure time when both are
    tried on the same checks: a search too short to find as good a plan (one round of 50
    skills: 0.72 of the time secure, against the plan in use's 0.9996) keeps the plan in use,
    itself, with its own secure fraction."""
    from dataclasses import replace

    planner = SimPlanner(lab, np.random.SeedSequence(3))
    world = planner.planning_world(lab)
    in_use, held = planner.values_for(world)
    planner.settings = replace(planner.settings, plan_rounds=1, plan_decisions=50,
                               plan_decisions_per_action=5)
    planner.plans = 1
    _, weak = planner.values_for(world)
    assert weak < held                                   # alone, the short search does worse
    kept, secure = planner.values_for(world, previous=in_use)
    assert kept is in_use and secure == held
