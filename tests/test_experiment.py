"""The protocol end to end on the fast simulator: reproducible, learning, and general."""

import json

import numpy as np
import pytest

from maggie_hw.cli import main
from maggie_hw.runs.many import simulate
from maggie_hw.sim.env import SimEnv
from maggie_hw.vocabulary import REJECTED

FUN = 2


def greedy(agent, inner, states):
    feasible = agent.layout.feasible(states)
    values = agent.policy.values(inner, states, feasible)
    return agent.scenario.actions[feasible[int(np.argmax(values))]].name


def metrics(result):
    return {p: m.as_dict() for p, m in result.phases.items()}


def test_same_seed_same_numbers(lab):
    a = simulate(lab, "oql", 11, hours={"explore": 1, "exploit": 1})
    b = simulate(lab, "oql", 11, hours={"explore": 1, "exploit": 1})
    c = simulate(lab, "oql", 12, hours={"explore": 1, "exploit": 1})
    assert metrics(a) == metrics(b)
    assert all(np.array_equal(x, y) for x, y in zip(a.agent.policy.tables.tables,
                                                     b.agent.policy.tables.tables))
    assert metrics(a) != metrics(c)


def test_phase_ends_at_first_decision_after_its_end(lab):
    steps = []
    r = simulate(lab, "random", 3, hours={"explore": 0.5, "exploit": 0.25}, on_step=steps.append)
    explore = [s for s in steps if s.phase == "explore"]
    assert explore[-1].before.time_s < 1800 <= explore[-1].after.time_s
    assert r.phases["explore"].duration_s == pytest.approx(explore[-1].after.time_s)
    assert r.phases["explore"].decisions == len(explore)
    total = r.phases["explore"].duration_s + r.phases["exploit"].duration_s
    assert total == pytest.approx(steps[-1].after.time_s)


def test_every_step_that_ran_is_learned_from(lab):
    steps = []
    r = simulate(lab, "oql", 5, hours={"explore": 1, "exploit": 0.5}, on_step=steps.append)
    ran = [s for s in steps if s.status in ("succeeded", "failed")]
    assert ran == [s for s in steps if s.update is not None]
    assert [s.update.index for s in ran] == list(range(len(ran)))
    assert r.agent.updates == len(ran)
    exploit = [s for s in ran if s.phase == "exploit"]
    assert exploit and all(s.update.alpha == 0.0001 for s in exploit)


def test_rejected_action_takes_no_time_and_gives_no_reward(lab):
    env = SimEnv(lab)
    obs, _ = env.reset(seed=0)
    _, reward, _, _, info = env.step(lab.action_index("play"))     # far from the player
    assert info["status"] == REJECTED and reward == 0.0 and env.time_s == 0.0


def test_oql_learns_the_papers_chain(lab):
    """§9: with fun dominant, far from the player and no music: go to player, play, dance."""
    agent = simulate(lab, "oql", 0).agent
    assert greedy(agent, FUN, (0, 1, 1)) == "go_to_player"       # far, not_listening, plugged
    assert greedy(agent, FUN, (1, 1, 0)) == "play"               # near_off, not_listening, unplugged
    assert greedy(agent, FUN, (2, 0, 0)) == "dance"              # near_on, listening, unplugged


def test_exploit_beats_explore_and_random(lab):
    seeds = range(4)
    oql = [simulate(lab, "oql", s) for s in seeds]
    rnd = [simulate(lab, "random", s) for s in seeds]
    explore = np.mean([r.phases["explore"].wellbeing_mean for r in oql])
    exploit = np.mean([r.phases["exploit"].wellbeing_mean for r in oql])
    random_exploit = np.mean([r.phases["exploit"].wellbeing_mean for r in rnd])
    assert exploit > explore > random_exploit


def test_a_scenario_that_is_not_the_lab_learns_its_chain(glass):
    """Thirst dominant: grasp the glass, fill it, drink from it, whatever the sofa's state."""
    agent = simulate(glass, "oql", 1).agent
    drink = 1 + glass.motivations.index("drink")
    for sofa in (0, 1):
        assert greedy(agent, drink, (0, sofa)) == "grasp"
        assert greedy(agent, drink, (1, sofa)) == "fill"
        assert greedy(agent, drink, (2, sofa)) == "drink"


def test_simulate_json_shape(capsys):
    code = main(["simulate", "--compare", "--seeds", "2", "--json", "--quiet",
                 "--explore-hours", "0.5", "--exploit-hours", "0.5"])
    assert code == 0
    out = json.loads(capsys.readouterr().out)
    assert out["scenario"] == "lab" and out["seeds"] == 2
    assert [r["policy"] for r in out["results"]] == ["oql", "flat", "no-collateral", "random", "model-based"]
    for r in out["results"]:
        assert set(r["phases"]) == {"explore", "exploit"}
        for m in r["phases"].values():
            assert {"wellbeing_mean", "secure_fraction", "depletions", "decisions"} <= set(m)
            assert 0.0 <= m["secure_fraction"] <= 1.0 and m["decisions"] > 0


def test_simulate_table_and_errors(capsys, tmp_path):
    assert main(["simulate", "--seeds", "2", "--quiet", "--explore-hours", "0.2",
                 "--exploit-hours", "0.2"]) == 0
    out = capsys.readouterr().out
    assert "| oql" in out and "explore" in out and "exploit" in out
    assert main(["simulate", "--scenario", str(tmp_path / "none.toml"), "--quiet"]) == 2
    assert "no such scenario file" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["simulate", "--policy", "greedy"])


def test_a_fractions_interval_stays_within_what_fractions_can_be():
    """Student's t gave ``79.4 ± 47.0 %`` and a ``secure_fraction_ci95`` of 1.06 on a few runs:
    a fraction's interval is a bootstrap over the runs, inside what they showed (so inside
    0..1), around their mean; the same runs give the same interval."""
    from maggie_hw.loop.stats import fraction_interval
    few = [0.999, 0.41, 0.97]
    lo, hi = fraction_interval(few)
    assert 0.41 <= lo < sum(few) / 3 < hi <= 0.999
    assert fraction_interval(few) == (lo, hi)
    assert fraction_interval([0.5, 0.5, 0.5]) == (0.5, 0.5)
    assert fraction_interval([0.3]) is None
    many = [1.0] * 19 + [0.0]                    # the t interval reaches past 1: this one not
    lo, hi = fraction_interval(many)
    assert 0.0 <= lo < 0.95 < hi <= 1.0
