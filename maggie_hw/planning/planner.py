"""Plan in the simulator: the value of each action in each planning state, by dynamic
programming on transitions sampled from the world as estimated.

The objective is Table 3's: time in the secure area first, then mean wellbeing. A skill's
reward is the seconds it spends with Wb >= secure plus ``wellbeing_weight`` x its integral
of Wb; rewards are discounted per robot-second, by half-lives of minutes — a depletion half
an hour away still weighs on a decision now, where the paper's discount per decision sees
about five decisions ahead.

    1. estimate the numbers (planning.estimate) and build the estimated scenario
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

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import replace
from typing import Any

import numpy as np
from scipy import sparse
from scipy.sparse.linalg import spsolve
from threadpoolctl import ThreadpoolController

from maggie_hw.decision.abstraction import StateAbstraction
from maggie_hw.decision.layout import ActionLayout
from maggie_hw.decision.model_based import Plan
from maggie_hw.decision.observation import Experience, Observation
from maggie_hw.errors import ConfigError
from maggie_hw.planning import fast_world
from maggie_hw.planning.estimate import Estimates, Estimator
from maggie_hw.scenario.model import Scenario
from maggie_hw.scenario.structure import relevant_objects, restrict
from maggie_hw.sim.world import World

MIN_ROUNDS, PATIENCE = 4, 2           # rounds a plan takes at least; it stops after this many find no better
DENSE_STATES = 256                  # reached states up to which a policy is evaluated densely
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

    def ids_of(self, keys: np.ndarray) -> np.ndarray:
        """The ids of an array of keys (each distinct key looked up once)."""
        distinct, inverse = np.unique(keys, return_inverse=True)
        return np.array([self.id(int(k)) for k in distinct], dtype=np.int64)[inverse]

    def ranks(self) -> np.ndarray:
        """Each id's position among the keys in increasing order."""
        order = sorted(range(len(self.keys)), key=self.keys.__getitem__)
        rank = np.empty(len(order), dtype=np.int64)
        rank[order] = np.arange(len(order))
        return rank


def sample(scenario: Scenario, abstraction: StateAbstraction, rng: np.random.Generator,
           decisions: int, plan: Plan | None, epsilon: float, wellbeing_weight: float) -> Samples:
    """Run ``decisions`` skills in a fresh World of ``scenario``: at random, or greedily on
    ``plan`` with random choices at rate ``epsilon``. States are planning-state keys (an
    object array where a key may not fit 64 bits)."""
    layout = ActionLayout(scenario)
    world = World(scenario, rng)
    key = abstraction.key
    key_type = np.int64 if abstraction.size < 2 ** 63 else object
    s_, a_, r_, t_, n_ = (np.empty(decisions, dtype=key_type), np.empty(decisions, dtype=np.int64),
                          np.empty(decisions), np.empty(decisions), np.empty(decisions, dtype=key_type))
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
        s_[i], a_[i], n_[i] = k, a, k2
        r_[i] = (metrics.secure_s - secure) + wellbeing_weight * (metrics.wellbeing_integral - wb)
        t_[i] = world.t - t0
        k = k2
    return s_, a_, r_, t_, n_


_controller: ThreadpoolController | None = None


def _one_blas_thread() -> Any:
    """A context in which the BLAS runs on one thread (the libraries are looked up once)."""
    global _controller
    if _controller is None:
        _controller = ThreadpoolController()
    return _controller.limit(limits=1, user_api="blas")


class Model:
    """The empirical semi-Markov model of some samples, over the planning states they reached:
    each (state, action) pair met, its mean reward, and for its transitions the next state and
    the time they took. Built once per round; ``solve`` discounts it by each half-life."""

    def __init__(self, samples: Samples, n_states: int, n_actions: int,
                 dense_up_to: int | None = DENSE_STATES) -> None:
        s, a, r, tau, s2 = samples
        self.n_states, self.n_actions = n_states, n_actions
        self.states, compact = np.unique(np.concatenate([s, s2]), return_inverse=True)
        cs, self.next = compact[:len(s)], compact[len(s):]
        pairs, self.pair_of, self.counts = np.unique(cs * n_actions + a, return_inverse=True,
                                                     return_counts=True)
        self.pair_state, self.pair_action = pairs // n_actions, pairs % n_actions
        self.reward = np.bincount(self.pair_of, weights=r) / self.counts
        self.tau = tau
        self.policy: np.ndarray | None = None   # the last policy solved on it, pair per state
        self.dense = dense_up_to is None or len(self.states) <= dense_up_to
        # each pair's transitions summed into one cell per next state: (pair, next) -> column
        self.cells, self.cell_of = np.unique(self.pair_of * len(self.states) + self.next,
                                             return_inverse=True)

    def transitions(self, rho: float) -> np.ndarray | sparse.csr_matrix:
        """E[exp(-rho tau); next state] for each pair: pairs x reached states, dense for a few
        hundred states, sparse beyond (a pair leads to a few of them)."""
        m = len(self.states)
        weight = np.bincount(self.cell_of, weights=np.exp(-rho * self.tau), minlength=len(self.cells))
        rows = self.cells // m
        if self.dense:
            trans = np.zeros((len(self.counts), m))
            trans[rows, self.cells % m] = weight / self.counts[rows]
            return trans
        return sparse.csr_matrix((weight / self.counts[rows], (rows, self.cells % m)),
                                 shape=(len(self.counts), m))


def evaluate(trans: np.ndarray | sparse.csr_matrix, reward: np.ndarray) -> np.ndarray:
    """The values v = reward + trans v of one policy: a dense solve for a few hundred states,
    a sparse one (SuperLU) beyond, where a dense one grows with the cube (measured: 0.7 ms
    dense at 160 states, 8 ms at 480 against 1.4 ms sparse; a sparse one's own overhead
    makes it the slower below)."""
    n = trans.shape[0]
    if isinstance(trans, np.ndarray):
        return np.linalg.solve(np.eye(n) - trans, reward)
    return np.asarray(spsolve((sparse.identity(n, format="csr") - trans).tocsc(), reward))


def solve(samples: Samples | Model, n_states: int, n_actions: int, half_life_s: float,
          max_iterations: int = 100, start: np.ndarray | None = None) -> np.ndarray:
    """Semi-Markov policy iteration on the samples' empirical model; -inf where unsampled.

    Only the planning states the samples reached take part (a few hundred of the thousands
    the abstraction has), so each policy is evaluated exactly by one linear solve (dense or
    sparse: ``evaluate``) — value iteration would need thousands of sweeps at a discount this
    close to 1. A state reached but never left in the samples is worth 0 (so is avoided when
    in doubt). ``start`` is a policy to improve from (another half-life's on the same model:
    a few steps instead of eight). The solves are small and run on one thread
    (``threadpoolctl``): a BLAS that spreads a 100 x 100 solve over every core waits for
    the others on a loaded machine (measured: 5 ms a solve against 0.3), and its sums
    would depend on how many threads it had."""
    model = samples if isinstance(samples, Model) else Model(samples, n_states, n_actions)
    trans = model.transitions(math.log(2.0) / half_life_s)
    reward, pair_state = model.reward, model.pair_state
    m = len(model.states)
    pair = np.arange(len(reward))
    if start is not None:           # another half-life's policy on the same model: fewer steps
        choice = start.copy()
    else:                           # the pair with the best immediate reward (the last of equals)
        best_r = np.full(m, -np.inf)
        np.maximum.at(best_r, pair_state, reward)
        first = reward >= best_r[pair_state]
        choice = np.full(m, -1)
        np.maximum.at(choice, pair_state[first], pair[first])
    idx = np.flatnonzero(choice >= 0)
    q_pairs = reward
    with _one_blas_thread():
        for _ in range(max_iterations):
            v = np.zeros(m)
            v[idx] = evaluate(trans[choice[idx]][:, idx], reward[choice[idx]])
            q_pairs = reward + trans @ v
            # improve where a pair near the state's best beats the current choice by more than
            # rounding (the last such pair); elsewhere the choice stays
            top = np.full(m, -np.inf)
            np.maximum.at(top, pair_state, q_pairs)
            current = q_pairs[choice[pair_state]]
            wins = (q_pairs >= top[pair_state] - 1e-9) \
                & (q_pairs > current + 1e-9 * np.maximum(1.0, np.abs(current)))
            winner = np.full(m, -1)
            np.maximum.at(winner, pair_state[wins], pair[wins])
            better = np.where(winner >= 0, winner, choice)
            if np.array_equal(better, choice):
                break
            choice = better
    q = np.full((model.n_states, model.n_actions), -np.inf)
    q[model.states[pair_state], model.pair_action] = q_pairs
    model.policy = choice
    return q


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
