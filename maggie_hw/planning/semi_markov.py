"""The planner's model of a world: skills sampled in it, counted into an empirical
semi-Markov model over the planning state (each skill's reward and duration, where it
leads), and solved — the policy that keeps the most discounted secure time, then wellbeing.

``planner.SimPlanner`` draws the samples in rounds, each round's plan steering the next
round's samples, and keeps the best plan tried. Small models are solved densely, large
ones sparsely; BLAS runs on one thread (the robot's other work has the rest).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from scipy import sparse
from scipy.sparse.linalg import spsolve
from threadpoolctl import ThreadpoolController

from maggie_hw.decision.abstraction import StateAbstraction
from maggie_hw.decision.layout import ActionLayout
from maggie_hw.decision.model_based import Plan
from maggie_hw.scenario.model import Scenario
from maggie_hw.sim.world import World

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


