"""The compiled planning world (planning.fast_world) is the Python world (sim.world).

Where nothing is random (no events, no variation), the two run the same actions to the same
planning states at the same times, with the same secure seconds and integral of Wb — from the
start, through collateral transitions, a depletion and a charge that runs until the battery is
full. Where the world is random, the same seeded numbers of skills agree within their
sampling error (no clock involved: fixed seeds, fixed counts). A plan made with it is the
same on every run.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from maggie_hw.decision.layout import ActionLayout
from maggie_hw.planning import fast_world
from maggie_hw.planning.planner import SimPlanner
from maggie_hw.scenario import load_scenario
from maggie_hw.scenario.model import Scenario
from maggie_hw.sim.world import World

FAILED = "failed"


def planner_world(name: str) -> tuple[Scenario, SimPlanner]:
    prior = load_scenario(name)
    planner = SimPlanner(prior, np.random.SeedSequence([1]))
    return planner.planning_world(prior), planner


def python_replay(scenario: Scenario, planner: SimPlanner, seed: int, decisions: int,
                  never_charge_until: int = 0):
    """Random feasible actions in the Python world (none that charges in the first
    ``never_charge_until``): the actions, and what the compiled world's replay reports, as
    the Python world saw it."""
    rng = np.random.default_rng(seed)
    world = World(scenario, rng)
    layout = ActionLayout(scenario)
    obs = world.observation()
    actions, keys, out, status = [], [planner.abstraction.key(obs)], [(world.t, 0.0, 0.0)], []
    for _ in range(decisions):
        feasible = layout.feasible(obs.states)
        if len(actions) < never_charge_until:
            feasible = [f for f in feasible if scenario.actions[f].until is None] or feasible
        a = feasible[int(rng.integers(len(feasible)))]
        result = world.run(a)
        obs = world.observation()
        actions.append(a)
        keys.append(planner.abstraction.key(obs))
        out.append((world.t, world.metrics.secure_s, world.metrics.wellbeing_integral))
        status.append(1 if result.status == FAILED else 0)
    return actions, np.array(keys), np.array(out), np.array(status), world


def test_without_chance_the_compiled_world_is_the_python_world():
    scenario, planner = planner_world("lab")
    exact = replace(scenario, events=())               # nothing random left in the lab
    actions, keys, out, status, world = python_replay(exact, planner, 3, 600, never_charge_until=150)
    assert world.metrics.depletions >= 1, "the random actions should run the battery flat once"
    got_keys, got_out, got_status = fast_world.FastWorld(exact, planner.abstraction).replay(0, actions)
    assert got_keys.tolist() == keys.tolist()
    assert got_status.tolist() == status.tolist()
    np.testing.assert_allclose(got_out[:, 0], out[:, 0], rtol=0, atol=1e-6)      # robot time, s
    np.testing.assert_allclose(got_out[:, 1], out[:, 1], rtol=0, atol=1e-6)      # secure s
    np.testing.assert_allclose(got_out[:, 2], out[:, 2], rtol=1e-9, atol=1e-6)   # integral of Wb


def bootstrap_se(x: np.ndarray, statistic, rng: np.random.Generator, b: int = 300) -> float:
    """The standard error of ``statistic(x)``, by resampling ``x`` (the lengths are skewed: the
    normal theory's error of a standard deviation is too narrow for them)."""
    return float(np.std([statistic(x[rng.integers(len(x), size=len(x))]) for _ in range(b)], ddof=1))


@pytest.mark.parametrize("name", ["lab", "lab_real", "lab_elsewhere"])
def test_with_chance_the_two_worlds_agree_within_their_sampling_error(name):
    """The same random feasible actions, many times over: for each action its mean length,
    the spread of its lengths and how often it fails, and the secure fraction, agree within
    five standard errors (lab_real: variation, failures by themselves, drains that differ
    from run to run, fading; the CD ends at random). The means alone passed with the spread
    or the failures by themselves left out of the compiled world."""
    scenario, planner = planner_world(name)
    fast = fast_world.FastWorld(scenario, planner.abstraction)
    lengths: dict[str, list[list[float]]] = {"python": [], "compiled": []}
    fails: dict[str, list[np.ndarray]] = {"python": [], "compiled": []}
    same: list[np.ndarray] = []          # steps begun in the same planning state in both worlds
    secure: dict[str, list[float]] = {"python": [], "compiled": []}
    for seed in range(12):
        actions, keys, out, status, _ = python_replay(scenario, planner, 100 + seed, 400)
        got_keys, got, got_status = fast.replay(seed, actions)
        same.append((keys[:-1] == got_keys[:-1]).reshape(len(actions), -1).all(axis=1))
        for which, o, st in (("python", out, status), ("compiled", got, got_status)):
            lengths[which].append(np.diff(o[:, 0]).tolist())
            fails[which].append(np.asarray(st))
            secure[which].append(o[-1, 1] / o[-1, 0])
        lengths.setdefault("actions", []).append(actions)
    acts = np.concatenate(lengths["actions"])
    rng = np.random.default_rng(0)
    for a in np.unique(acts):
        what = scenario.actions[a].name
        py = np.concatenate(lengths["python"])[acts == a]
        co = np.concatenate(lengths["compiled"])[acts == a]
        se = np.sqrt(py.var(ddof=1) / len(py) + co.var(ddof=1) / len(co)) + 1e-9
        assert abs(py.mean() - co.mean()) <= 5 * se + 1e-6, (what, py.mean(), co.mean())
        sd = lambda x: float(x.std(ddof=1))                          # noqa: E731
        se_sd = np.hypot(bootstrap_se(py, sd, rng), bootstrap_se(co, sd, rng)) + 1e-6
        assert abs(sd(py) - sd(co)) <= 5 * se_sd, (what, "spread", sd(py), sd(co))
        # how often it fails, where it began in the same state (a CD that ended in one world
        # and not the other makes the same dance fail in one of them)
        here = (acts == a) & np.concatenate(same)
        fp = np.concatenate(fails["python"])[here].mean()
        fc = np.concatenate(fails["compiled"])[here].mean()
        pooled = (fp + fc) / 2
        se_f = np.sqrt(pooled * (1 - pooled) * 2 / max(here.sum(), 1)) + 1e-9
        assert abs(fp - fc) <= 5 * se_f + 1e-9, (what, "failures", fp, fc)
    py, co = np.array(secure["python"]), np.array(secure["compiled"])
    se = np.sqrt(py.var(ddof=1) / len(py) + co.var(ddof=1) / len(co)) + 1e-9
    assert abs(py.mean() - co.mean()) <= 5 * se, (py.mean(), co.mean())


def test_the_same_seed_gives_the_same_samples_and_the_same_plan():
    scenario, planner = planner_world("lab_real")
    fast = fast_world.FastWorld(scenario, planner.abstraction)
    one, two = fast.samples(7, 500, None, 1.0, 0.001), fast.samples(7, 500, None, 1.0, 0.001)
    assert all(np.array_equal(x, y) for x, y in zip(one, two))
    assert not np.array_equal(one[3], fast.samples(8, 500, None, 1.0, 0.001)[3])
    plans = [SimPlanner(load_scenario("lab"), np.random.SeedSequence([4])).values_for(scenario)
             for _ in range(2)]
    assert plans[0][1] == plans[1][1]
    assert plans[0][0].index == plans[1][0].index
    assert np.array_equal(plans[0][0].q, plans[1][0].q)


def test_what_it_cannot_render_is_said_and_planned_in_python():
    drift = load_scenario("lab_drift")
    planner = SimPlanner(drift, np.random.SeedSequence([1]))
    assert fast_world.supported(drift, planner.abstraction) == "it drifts"
    with pytest.raises(ValueError, match="cannot be planned compiled: it drifts"):
        fast_world.FastWorld(drift, planner.abstraction)


def test_the_reference_planner_and_the_shipped_one_both_plan_the_lab_well():
    prior = load_scenario("lab")
    for reference in (False, True):
        planner = SimPlanner(prior, np.random.SeedSequence([2]), reference=reference)
        _, secure = planner.values_for(planner.world_scenario)
        assert secure > 0.97, (reference, secure)


def test_a_charge_that_stalls_fails_at_its_deadline_in_both_worlds():
    """The dock gives no charge: the Python world and the robot fail the charge at its
    deadline (``until_patience_s``), and so does the compiled world a plan is made in — a plan
    for such a world expects the charge to take its patience and fail, not to end at once."""
    from maggie_hw.scenario.model import until_patience_s

    from conftest import lab_variant

    stalled = lab_variant(('rates = [{ when = { dock = "plugged" }, rate_per_minute = 2.0 }]',
                           'rates = [{ when = { dock = "plugged" }, rate_per_minute = 0.0 }]'))
    planner = SimPlanner(stalled, np.random.SeedSequence([1]))
    scenario = replace(planner.planning_world(stalled), events=())
    layout = ActionLayout(scenario)
    names = [a.name for a in scenario.actions]
    go, charge = names.index("go_to_player"), names.index("charge")
    world = World(scenario, np.random.default_rng(0))
    assert go in layout.feasible(world.observation().states)
    world.run(go)                                           # off the dock: a charge can begin
    begun, level = world.t, world.levels[0]
    result = world.run(charge)
    patience = until_patience_s(scenario.actions[charge], scenario.levels[0], level)
    assert result.status == FAILED and result.reason == "deadline passed"
    assert result.ended_s - begun == pytest.approx(patience)      # 3 x 30 s + 60 s, no rate to full
    assert patience == pytest.approx(150.0)
    _, got_out, got_status = fast_world.FastWorld(scenario, planner.abstraction).replay(0, [go, charge])
    assert got_status.tolist() == [0, 1]                    # the go-to succeeded, the charge failed
    np.testing.assert_allclose(got_out[-1, 0], world.t, rtol=0, atol=1e-6)   # at the same robot time
