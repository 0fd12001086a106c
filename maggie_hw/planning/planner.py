"""Plan in the simulator: the value of each action in each planning state, by dynamic
programming on transitions sampled from the world as estimated.

The objective is Table 3's: time in the secure area first, then mean wellbeing. A skill's
reward is the seconds it spends with Wb >= secure plus ``wellbeing_weight`` x its integral
of Wb; rewards are discounted per robot-second, by half-lives of minutes — a depletion half
an hour away still weighs on a decision now, where the paper's discount per decision sees
about five decisions ahead.

    1. estimate the numbers (planning.estimator) and build the estimated scenario
    2. up to ``plan_rounds`` rounds of: sample ``plan_decisions`` skills (or
       ``plan_decisions_per_action`` per action planned over, if more) in a world of it — at
       random in the first round, then following the round before's plan (random with
       probability ``plan_epsilon``); on the empirical model of the last two rounds'
       samples, semi-Markov policy iteration over the planning states they reached
           Q(s, a) = mean r + sum_s' P(s' | s, a) E[exp(-rho tau) | s, a, s'] V(s')
       once for each of ``half_lives_h``; try each plan greedily for ``plan_check_runs`` x
       ``plan_check_hours`` in the estimated world (the same runs for every plan: common
       random numbers). After ``MIN_ROUNDS``, two rounds that find nothing better end it.
    3. keep the plan that held the most secure time — the previous plan competes too

The world is ``planning.fast_world`` (compiled) wherever it renders the scenario, else
``sim.World``; ``SimPlanner(..., reference=True)`` plans as the planner was first built, for
``bench/planner.py`` to measure against.

Why so: the planning state is coarse, so what follows an action depends on the policy that
led there; sampling under the plan being made corrects the model where it matters, and
trying each plan in the simulator guards against a model that misleads. The same aliasing
makes a long horizon harmful: the errors compound around the robot's daily cycle, and
looking minutes ahead plans better than hours. ``bench/planner.py`` measures each design.
Everything is seeded: the same experience gives the same plan. Nothing is planned again
while no estimate has moved by more than ``replan_tolerance``.

Only the objects that can matter are planned over (``scenario.structure.relevant_objects``):
the world is simulated without the rest, so a thousand lamps cost the planner nothing. The
planning states are the ones the samples reach — a few thousand however many the
abstraction could name — numbered as they are met and ordered by their keys, so the plan
is the same as over the whole (astronomically large) table would be.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import replace
from typing import Any

import numpy as np

from maggie_hw.decision.abstraction import StateAbstraction
from maggie_hw.decision.layout import ActionLayout
from maggie_hw.decision.model_based import Plan
from maggie_hw.decision.observation import Experience, Observation, experience_from
from maggie_hw.errors import ConfigError
from maggie_hw.planning import fast_world
from maggie_hw.planning.estimates import Estimates
from maggie_hw.planning.estimator import Estimator
from maggie_hw.planning.semi_markov import (
    DENSE_STATES,
    MAX_REACHED_STATES,
    Model,
    Registry,
    Samples,
    sample,
    solve,
)
from maggie_hw.scenario.model import Scenario
from maggie_hw.scenario.structure import relevant_objects, restrict
from maggie_hw.sim.world import World

MIN_ROUNDS, PATIENCE = 4, 2           # rounds a plan takes at least; it stops after this many find no better
def planned_over(prior: Scenario) -> tuple[tuple[int, ...], tuple[int, ...]]:
    """The objects a plan's states are made of (those that can matter) and their actions, in
    the order of a plan's columns."""
    objects = relevant_objects(prior)
    return objects, tuple(g for o in objects for g in prior.objects[o].actions)


class SimPlanner:
    """``decision.model_based.Planner`` by sampling the estimated world (see the module)."""

    def __init__(self, prior: Scenario, seed: np.random.SeedSequence, reference: bool = False) -> None:
        self.prior = prior
        self.reference = reference      # plan as first built (bench/planner.py measures against it)
        self.settings = prior.personality.model_based
        self.planned_objects, self.planned_actions = planned_over(prior)
        self.world_scenario = restrict(prior, self.planned_objects)   # as its needs see it
        self.abstraction = StateAbstraction(self.world_scenario, self.settings.level_bins)
        self.estimator = Estimator(prior)
        self.seed = seed
        self.estimates: Estimates | None = None
        self._planned_on: dict[str, tuple[float, tuple[float, float] | None]] | None = None
        self.plans = 0
        self.seconds = 0.0              # wall time spent estimating and planning, for the benchmark

    def observe(self, record: Experience) -> None:
        self.estimator.add(record)

    def state(self) -> dict[str, Any]:
        """The estimator's state (and no record after it: each is sorted in as observed)."""
        return {"estimator": self.estimator.state(), "after": []}

    def restore(self, state: dict[str, Any]) -> None:
        """The estimator as ``state`` says, with the records observed after it sorted in."""
        self.estimator.restore(state["estimator"])
        for entry in state["after"]:
            self.observe(experience_from(entry))

    def plan(self, previous: Plan | None) -> Plan:
        start = time.perf_counter()
        estimates = self.estimator.estimates()
        self.estimates = estimates
        values = {e.key: (e.value, e.ci) for e in estimates.items}
        if previous is not None and self._planned_on is not None \
                and not moved(values, self._planned_on, self.settings.replan_tolerance):
            self.seconds += time.perf_counter() - start
            return previous
        worlds = None
        if self.settings.plan_worlds > 1 and estimates.draw is not None:
            # worlds whose numbers are drawn from their intervals: a plan that holds in all
            draws = np.random.default_rng([*self.seed.generate_state(2), 11, self.plans])
            worlds = [self.planning_world(estimates.draw(draws)) for _ in range(self.settings.plan_worlds)]
        plan, secure = self.values_for(self.planning_world(estimates.scenario), previous, worlds)
        self.seconds += time.perf_counter() - start
        self._planned_on = values
        self.plans += 1
        plan.version, plan.made_at = self.plans, self.estimator.records
        plan.notes = {"checked_secure": secure}
        return plan

    def planning_world(self, estimated: Scenario) -> Scenario:
        """The world a plan is made in: the estimated one, its relevant objects only, and its
        levels read exactly where a gauge's noise is under a tenth of a planning bin (there it
        changes no decision, and reading every sample would cost the planner dearly)."""
        bins = self.settings.level_bins
        levels = tuple(replace(lv, reading=None) if lv.reading is not None and
                       lv.reading.noise < (lv.maximum - lv.minimum) / bins / 10 else lv
                       for lv in estimated.levels)
        return restrict(replace(estimated, levels=levels), self.planned_objects)

    def values_for(self, scenario: Scenario, previous: Plan | None = None,
                   worlds: Sequence[Scenario] | None = None) -> tuple[Plan, float]:
        """The best plan found for ``scenario`` (this planner's world: the relevant objects
        only), and the secure fraction it held when tried (seeded by this planner's seed and
        its plan count). ``previous`` competes too. With ``worlds`` (the same structure, other
        numbers: drawn from the estimates' intervals) each round samples the next of them,
        and a plan is tried once in each: the one that holds best across them is kept.

        The skills are sampled and the plans tried in the compiled world
        (``planning.fast_world``) where it renders the scenario, else in ``sim.World``;
        ``reference`` plans as the planner was first built (``sim.World``, a dense solve
        from scratch each time), for ``bench/planner.py`` to measure against."""
        st = self.settings
        state = self.seed.generate_state(2)
        rng = np.random.default_rng([*state, self.plans])
        each = list(worlds or [scenario])
        if not self.reference and fast_world.supported(scenario, self.abstraction) is None:
            fast = [fast_world.FastWorld(w, self.abstraction) for w in each]
            check_seeds = [int(s) for s in np.random.default_rng([*state, 7]).integers(
                2 ** 62, size=max(st.plan_check_runs, len(fast)))]
            tried = [(f, [check_seeds[k]]) for k, f in enumerate(fast)] if worlds else \
                [(fast[0], check_seeds[:st.plan_check_runs])]

            def draw(turn: int, plan: Plan | None, epsilon: float, decisions: int) -> Samples:
                return fast[turn % len(fast)].samples(int(rng.integers(2 ** 62)), decisions, plan,
                                                      epsilon, st.wellbeing_weight)

            def held(plan: Plan) -> float:
                return sum(f.check(s, st.plan_check_hours, plan) for f, seeds in tried for s in seeds) \
                    / sum(len(seeds) for _, seeds in tried)
        else:
            checks = [np.random.SeedSequence([*state, 7, k]) for k in range(st.plan_check_runs)]
            runs = [(w, [np.random.SeedSequence([*state, 7, k])]) for k, w in enumerate(worlds)] \
                if worlds else [(scenario, checks)]

            def draw(turn: int, plan: Plan | None, epsilon: float, decisions: int) -> Samples:
                return sample(each[turn % len(each)], self.abstraction, rng, decisions, plan, epsilon,
                              st.wellbeing_weight)

            def held(plan: Plan) -> float:
                return sum(try_plan(w, self.abstraction, plan, st.plan_check_hours, seeds)
                           for w, seeds in runs) / len(runs)
        return self._rounds(scenario, draw, held, previous)

    def _rounds(self, scenario: Scenario, draw: Callable[[int, Plan | None, float, int], Samples],
                held: Callable[[Plan], float], previous: Plan | None) -> tuple[Plan, float]:
        """``plan_rounds`` rounds of sampling (``draw``: state keys, actions, rewards, lengths,
        next keys), solving for each half-life and trying each plan (``held``)."""
        st = self.settings
        na = len(scenario.actions)
        best: Plan | None = None
        best_secure = -1.0
        if previous is not None:
            best, best_secure = previous, held(previous)
        recent: list[Samples] = []
        behaviour: Plan | None = None
        registry = Registry()
        decisions = max(st.plan_decisions, st.plan_decisions_per_action * na)
        found_at = -1
        for turn in range(st.plan_rounds):
            s, a, r, tau, s2 = draw(turn, behaviour, 1.0 if behaviour is None else st.plan_epsilon,
                                    decisions)
            recent = [*recent[-1:], (registry.ids_of(s), a, r, tau, registry.ids_of(s2))]
            if len(registry.keys) > MAX_REACHED_STATES:
                raise ConfigError(f"model-based reached {len(registry.keys)} planning states in "
                                  f"{scenario.name}: more than the {MAX_REACHED_STATES} it can plan over")
            # states numbered in the order of their keys: the same plan as over the whole table
            rank = registry.ranks()
            index = {k: int(rank[i]) for i, k in enumerate(registry.keys)}
            ids, a, r, tau, ids2 = (np.concatenate(parts) for parts in zip(*recent))
            model = Model((rank[ids], a, r, tau, rank[ids2]), len(rank), na,
                          dense_up_to=None if self.reference else DENSE_STATES)
            round_best, round_secure = None, -1.0
            for half_life in st.half_lives_h:
                values = solve(model, len(rank), na, half_life * 3600.0,
                               start=None if self.reference else model.policy)
                plan = Plan(values, index)
                secure = held(plan)
                if secure > round_secure:
                    round_best, round_secure = plan, secure
            behaviour = round_best
            if round_secure > best_secure:
                best, best_secure, found_at = round_best, round_secure, turn
            if turn + 1 >= MIN_ROUNDS and turn - found_at >= PATIENCE:
                break                   # two rounds found nothing better: the plan has settled
        assert best is not None
        return best, best_secure


def greedy_action(layout: ActionLayout, abstraction: StateAbstraction, plan: Plan, obs: Observation,
                  rng: np.random.Generator) -> int:
    """The plan's best feasible action for ``obs``; one at random where it has no value."""
    feasible = layout.feasible(obs.states)
    values = plan.values(abstraction.key(obs), feasible)
    if np.isfinite(values).any():
        return feasible[int(np.argmax(values))]
    return feasible[int(rng.integers(len(feasible)))]


def try_plan(scenario: Scenario, abstraction: StateAbstraction, plan: Plan, hours: float,
             seeds: Sequence[np.random.SeedSequence]) -> float:
    """Mean fraction of time secure of the plan, greedy, over runs of ``hours`` from the start."""
    if not seeds or hours <= 0:
        return 0.0
    layout = ActionLayout(scenario)
    total = 0.0
    for seed in seeds:
        rng = np.random.default_rng(seed)
        world = World(scenario, rng)
        obs = world.observation()
        while world.t < hours * 3600.0:
            world.run(greedy_action(layout, abstraction, plan, obs, rng))
            obs = world.observation()
        total += world.metrics.secure_fraction
    return total / len(seeds)


# numbers that are fractions: a change of tolerance x this, at least, matters to a plan
FRACTIONS = (".spread", ".failure_probability", ".rate_spread", ".reading.noise")
FRACTION_FLOOR = 0.1


Number = tuple[float, "tuple[float, float] | None"]      # an estimate and its 95 % interval


def moved(new: dict[str, Number], old: dict[str, Number], tolerance: float) -> bool:
    """Whether any estimate moved by more than ``tolerance``, relative to its size (for a
    fraction — a probability, a spread — to at least ``FRACTION_FLOOR``), and out of the
    interval it had: a CD's mean seen to end three times wobbles by far more than 10 %
    from one sighting to the next, which the plan made on it already allowed for."""
    for key, (value, _) in new.items():
        if key not in old:
            return True
        before, ci = old[key]
        floor = FRACTION_FLOOR if key.endswith(FRACTIONS) else 1e-6
        if abs(value - before) > tolerance * max(abs(before), floor) and (
                ci is None or not ci[0] <= value <= ci[1]):
            return True
    return False
