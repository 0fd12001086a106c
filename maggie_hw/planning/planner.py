"""Plan in the simulator: the value of each action in each planning state, by dynamic
programming on transitions sampled from the world as estimated.

The objective is Table 3's: time in the secure area first, then mean wellbeing. A skill's
reward is the seconds it spends with Wb >= secure plus ``wellbeing_weight`` x its integral
of Wb; rewards are discounted per robot-second, by half-lives of minutes — a depletion half
an hour away still weighs on a decision now, where the paper's discount per decision sees
about five decisions ahead.

    1. estimate the numbers (planning.estimate) and build the estimated scenario
    2. ``plan_rounds`` rounds of: sample ``plan_decisions`` skills (or
       ``plan_decisions_per_action`` per action planned over, if more) in a World of it — at
       random in the first round, then following the round before's plan (random with
       probability ``plan_epsilon``); on the empirical model of the last two rounds'
       samples, semi-Markov policy iteration over the planning states they reached
           Q(s, a) = mean r + sum_s' P(s' | s, a) E[exp(-rho tau) | s, a, s'] V(s')
       once for each of ``half_lives_h``; try each plan greedily for ``plan_check_runs`` x
       ``plan_check_hours`` in the estimated world (the same runs for every plan: common
       random numbers)
    3. keep the plan that held the most secure time — the previous plan competes too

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

import math
import time
from collections.abc import Sequence
from dataclasses import replace

import numpy as np

from maggie_hw.decision.abstraction import StateAbstraction
from maggie_hw.decision.layout import ActionLayout
from maggie_hw.decision.model_based import Plan
from maggie_hw.decision.observation import Experience, Observation
from maggie_hw.errors import ConfigError
from maggie_hw.planning.estimate import Estimates, Estimator
from maggie_hw.scenario.model import Scenario
from maggie_hw.scenario.structure import relevant_objects, restrict
from maggie_hw.sim.world import World

MAX_REACHED_STATES = 20_000         # a dense model over more reached states would not fit
Samples = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]   # s, a, r, tau, s'


class Registry:
    """Planning-state keys numbered as they are met (a key may be any size of integer)."""

    def __init__(self) -> None:
        self.ids: dict[int, int] = {}
        self.keys: list[int] = []

    def id(self, key: int) -> int:
        found = self.ids.get(key)
        if found is None:
            found = self.ids[key] = len(self.keys)
            self.keys.append(key)
        return found

    def ranks(self) -> np.ndarray:
        """Each id's position among the keys in increasing order."""
        order = sorted(range(len(self.keys)), key=self.keys.__getitem__)
        rank = np.empty(len(order), dtype=np.int64)
        rank[order] = np.arange(len(order))
        return rank


def sample(scenario: Scenario, abstraction: StateAbstraction, rng: np.random.Generator,
           decisions: int, plan: Plan | None, epsilon: float, wellbeing_weight: float,
           registry: Registry) -> Samples:
    """Run ``decisions`` skills in a fresh World of ``scenario``: at random, or greedily on
    ``plan`` with random choices at rate ``epsilon``. States are ``registry`` ids."""
    layout = ActionLayout(scenario)
    world = World(scenario, rng)
    key = abstraction.key
    s_, a_, r_, t_, n_ = (np.empty(decisions, dtype=np.int64), np.empty(decisions, dtype=np.int64),
                          np.empty(decisions), np.empty(decisions), np.empty(decisions, dtype=np.int64))
    obs = world.observation()
    k = key(obs)
    metrics = world.metrics
    for i in range(decisions):
        feasible = layout.feasible(obs.states)
        a = -1
        if plan is not None and rng.random() >= epsilon:
            values = plan.values(k, feasible)
            if np.isfinite(values).any():
                a = feasible[int(np.argmax(values))]
        if a < 0:
            a = feasible[int(rng.integers(len(feasible)))]
        secure, wb, t0 = metrics.secure_s, metrics.wellbeing_integral, world.t
        world.run(a)
        obs = world.observation()
        k2 = key(obs)
        s_[i], a_[i], n_[i] = registry.id(k), a, registry.id(k2)
        r_[i] = (metrics.secure_s - secure) + wellbeing_weight * (metrics.wellbeing_integral - wb)
        t_[i] = world.t - t0
        k = k2
    return s_, a_, r_, t_, n_


def solve(samples: Samples, n_states: int, n_actions: int, half_life_s: float,
          max_iterations: int = 100) -> np.ndarray:
    """Semi-Markov policy iteration on the samples' empirical model; -inf where unsampled.

    Only the planning states the samples reached take part (a few hundred of the thousands
    the abstraction has), so each policy is evaluated exactly by one dense linear solve —
    value iteration would need thousands of sweeps at a discount this close to 1. A state
    reached but never left in the samples is worth 0 (so is avoided when in doubt)."""
    s, a, r, tau, s2 = samples
    rho = math.log(2.0) / half_life_s
    states, compact = np.unique(np.concatenate([s, s2]), return_inverse=True)
    cs, cs2 = compact[:len(s)], compact[len(s):]
    m = len(states)
    pairs, inverse, counts = np.unique(cs * n_actions + a, return_inverse=True, return_counts=True)
    pair_state, pair_action = pairs // n_actions, pairs % n_actions
    reward = np.bincount(inverse, weights=r) / counts
    trans = np.zeros((len(pairs), m))                   # E[exp(-rho tau); next state] per pair
    np.add.at(trans, (inverse, cs2), np.exp(-rho * tau))
    trans /= counts[:, None]
    # start from the pair with the best immediate reward in each state
    choice = np.full(m, -1)
    best_r = np.full(m, -np.inf)
    for k in np.argsort(reward, kind="stable"):
        if reward[k] >= best_r[pair_state[k]]:
            best_r[pair_state[k]], choice[pair_state[k]] = reward[k], k
    left = choice >= 0
    v = np.zeros(m)
    q_pairs = reward
    for _ in range(max_iterations):
        idx = np.flatnonzero(left)
        a_mat = np.eye(len(idx)) - trans[choice[idx]][:, idx]
        v = np.zeros(m)
        v[idx] = np.linalg.solve(a_mat, reward[choice[idx]])
        q_pairs = reward + trans @ v
        better = choice.copy()
        top = np.full(m, -np.inf)
        np.maximum.at(top, pair_state, q_pairs)
        for k in np.flatnonzero(q_pairs >= top[pair_state] - 1e-9):
            st = pair_state[k]
            if q_pairs[k] > q_pairs[choice[st]] + 1e-9 * max(1.0, abs(q_pairs[choice[st]])):
                better[st] = k
        if np.array_equal(better, choice):
            break
        choice = better
    q = np.full((n_states, n_actions), -np.inf)
    q[states[pair_state], pair_action] = q_pairs
    return q


def planned_over(prior: Scenario) -> tuple[tuple[int, ...], tuple[int, ...]]:
    """The objects a plan's states are made of (those that can matter) and their actions, in
    the order of a plan's columns."""
    objects = relevant_objects(prior)
    return objects, tuple(g for o in objects for g in prior.objects[o].actions)


class SimPlanner:
    """``decision.model_based.Planner`` by sampling the estimated world (see the module)."""

    def __init__(self, prior: Scenario, seed: np.random.SeedSequence) -> None:
        self.prior = prior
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

    def plan(self, experience: Sequence[Experience], previous: Plan | None) -> Plan:
        start = time.perf_counter()
        for record in experience[self.estimator.records:]:      # only what is new since last time
            self.estimator.add(record)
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
        plan.version, plan.made_at, plan.notes = self.plans, len(experience), {"checked_secure": secure}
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
        and a plan is tried once in each: the one that holds best across them is kept."""
        st = self.settings
        state = self.seed.generate_state(2)
        rng = np.random.default_rng([*state, self.plans])
        checks = [np.random.SeedSequence([*state, 7, k]) for k in range(st.plan_check_runs)]
        na = len(scenario.actions)
        if worlds:
            tried = [(w, [np.random.SeedSequence([*state, 7, k])]) for k, w in enumerate(worlds)]
        else:
            tried = [(scenario, checks)]

        def held(plan: Plan) -> float:
            return sum(try_plan(w, self.abstraction, plan, st.plan_check_hours, seeds)
                       for w, seeds in tried) / len(tried)

        best: Plan | None = None
        best_secure = -1.0
        if previous is not None:
            best, best_secure = previous, held(previous)
        recent: list[Samples] = []
        behaviour: Plan | None = None
        registry = Registry()
        decisions = max(st.plan_decisions, st.plan_decisions_per_action * na)
        for turn in range(st.plan_rounds):
            world = worlds[turn % len(worlds)] if worlds else scenario
            recent = [*recent[-1:], sample(world, self.abstraction, rng, decisions, behaviour,
                                           1.0 if behaviour is None else st.plan_epsilon,
                                           st.wellbeing_weight, registry)]
            if len(registry.keys) > MAX_REACHED_STATES:
                raise ConfigError(f"model-based reached {len(registry.keys)} planning states in "
                                  f"{scenario.name}: more than the {MAX_REACHED_STATES} it can plan over")
            # states numbered in the order of their keys: the same plan as over the whole table
            rank = registry.ranks()
            index = {k: int(rank[i]) for i, k in enumerate(registry.keys)}
            pooled: Samples = tuple(np.concatenate(parts) for parts in zip(*recent))  # type: ignore[assignment]
            s, a, r, tau, s2 = pooled
            ranked: Samples = (rank[s], a, r, tau, rank[s2])
            round_best, round_secure = None, -1.0
            for half_life in st.half_lives_h:
                plan = Plan(solve(ranked, len(rank), na, half_life * 3600.0), index)
                secure = held(plan)
                if secure > round_secure:
                    round_best, round_secure = plan, secure
            behaviour = round_best
            if round_secure > best_secure:
                best, best_secure = round_best, round_secure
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
