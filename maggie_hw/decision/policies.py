"""The paper's four ways of choosing and learning that the experiments compare.

Every policy values the feasible actions (selection is Boltzmann over those values, done
by the agent) and learns from one transition. ``oql`` is the paper's algorithm;
``no-collateral`` drops eq 11's sum; ``flat`` learns over the full product state; ``random``
gives every feasible action the same value and never learns. ``model-based``, our own, is
in ``decision.model_based``: it chooses by itself (``choose``) and learns from whole
experience records (``observe``).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Sequence

import numpy as np

from maggie_hw.decision.collateral import CollateralSums
from maggie_hw.decision.layout import ActionLayout, Actions, changed_objects
from maggie_hw.decision.learning import flat_update, oql_update
from maggie_hw.decision.observation import Experience, Observation
from maggie_hw.decision.qtables import FlatQTable, ObjectQTables, QTables
from maggie_hw.errors import ConfigError
from maggie_hw.scenario.model import StateVector


class Policy(ABC):
    name: str
    tables: QTables | None

    @abstractmethod
    def values(self, inner: int, states: StateVector, feasible: Sequence[int]) -> list[float]:
        """The Q-value of every action of ``feasible``, each valued by its own table."""

    def values_array(self, inner: int, states: StateVector, feasible: np.ndarray) -> np.ndarray:
        """``values`` for a numpy array of actions (large worlds), as an array."""
        return np.array(self.values(inner, states, feasible.tolist()), dtype=np.float64)

    def choose(self, obs: Observation, feasible: Actions,
               exploring: bool) -> tuple[int, list[float]] | None:
        """A policy that chooses by itself returns (index into ``feasible``, values); the
        paper's policies return None and the agent draws by Boltzmann (eqs 15-16)."""
        return None

    def observe(self, record: Experience) -> None:
        """Every skill that ran, whole (the paper's policies learn from ``learn`` alone)."""
        return None

    @abstractmethod
    def learn(self, action: int, inner: int, states: StateVector, reward: float,
              inner_next: int, states_next: StateVector, alpha: float,
              gamma: float) -> tuple[float, float]:
        """Update after ``action``; returns (Q before, Q after)."""


class StateArray:
    """The last state vector seen, as a numpy array, moved by the objects that changed."""

    def __init__(self, n_objects: int) -> None:
        self.states: StateVector | None = None
        self.current = np.zeros(n_objects, dtype=np.int64)

    def array(self, states: StateVector) -> np.ndarray:
        if self.states is None:
            self.current[:] = states
        else:
            for m in changed_objects(self.states, states):
                self.current[m] = states[m]
        self.states = states
        return self.current


class ObjectQPolicy(Policy):
    tables: ObjectQTables

    def __init__(self, layout: ActionLayout, initial_q: float, collateral: bool = True) -> None:
        self.name = "oql" if collateral else "no-collateral"
        self.collateral = collateral
        self.tables = ObjectQTables(layout, initial_q)
        self._obj = layout.action_obj
        self._local = layout.action_local
        self._sums = CollateralSums(self.tables) if collateral else None
        # where action a's entry of (inner, state) is in the tables' flat array:
        # base[a] + inner * per_inner[a] + state * per_state[a]
        t = self.tables
        na = np.array([max(n, 1) for n in layout.n_local], dtype=np.int64)
        ns = np.array(layout.n_states, dtype=np.int64)
        obj = np.array(layout.action_obj, dtype=np.int64)
        self._action_obj = obj
        self._base = t.offsets[obj] + np.array(layout.action_local, dtype=np.int64) if len(obj) \
            else np.zeros(0, dtype=np.int64)
        self._per_inner = (ns * na)[obj]
        self._per_state = na[obj]
        self._states = StateArray(len(layout.n_states))

    def values(self, inner: int, states: StateVector, feasible: Sequence[int]) -> list[float]:
        tables, obj, local = self.tables.tables, self._obj, self._local
        return [float(tables[obj[a]][inner, states[obj[a]], local[a]]) for a in feasible]

    def values_array(self, inner: int, states: StateVector, feasible: np.ndarray) -> np.ndarray:
        current = self._states.array(states)
        idx = (self._base[feasible] + inner * self._per_inner[feasible]
               + current[self._action_obj[feasible]] * self._per_state[feasible])
        return self.tables.flat[idx]

    def learn(self, action, inner, states, reward, inner_next, states_next, alpha, gamma):
        if self._sums is None:
            return oql_update(self.tables, action, inner, states, reward, inner_next, states_next,
                              alpha, gamma, collateral=False)
        return self._sums.update(action, inner, states, reward, inner_next, states_next, alpha, gamma)


class FlatQPolicy(Policy):
    name = "flat"
    tables: FlatQTable

    def __init__(self, layout: ActionLayout, initial_q: float) -> None:
        self.tables = FlatQTable(layout, initial_q)

    def values(self, inner: int, states: StateVector, feasible: Sequence[int]) -> list[float]:
        row = self.tables.row(inner, states)
        q0 = self.tables.initial_q
        return [q0] * len(feasible) if row is None else [row.get(a, q0) for a in feasible]

    def values_array(self, inner: int, states: StateVector, feasible: np.ndarray) -> np.ndarray:
        out = np.full(len(feasible), self.tables.initial_q)
        row = self.tables.row(inner, states)
        if row:
            touched = np.fromiter(row, dtype=np.int64, count=len(row))
            where = np.searchsorted(feasible, touched)
            hit = (where < len(feasible)) & (feasible[np.minimum(where, len(feasible) - 1)] == touched)
            out[where[hit]] = np.fromiter(row.values(), dtype=np.float64, count=len(row))[hit]
        return out

    def learn(self, action, inner, states, reward, inner_next, states_next, alpha, gamma):
        return flat_update(self.tables, action, inner, states, reward, inner_next, states_next,
                           alpha, gamma)


class RandomPolicy(Policy):
    """Uniform over the feasible actions; learns nothing."""

    name = "random"
    tables = None

    def values(self, inner: int, states: StateVector, feasible: Sequence[int]) -> list[float]:
        return [0.0] * len(feasible)

    def values_array(self, inner: int, states: StateVector, feasible: np.ndarray) -> np.ndarray:
        return np.zeros(len(feasible))

    def learn(self, action, inner, states, reward, inner_next, states_next, alpha, gamma):
        return 0.0, 0.0


POLICIES = ("oql", "flat", "no-collateral", "random")                  # the paper's, and its baselines
MODEL_BASED = "model-based"                                             # ours: see decision.model_based
ALL_POLICIES = (*POLICIES, MODEL_BASED)
LEARNING_POLICIES = tuple(p for p in POLICIES if p != "random")    # those a service can run


def make_policy(name: str, layout: ActionLayout, initial_q: float) -> Policy:
    if name == "oql":
        return ObjectQPolicy(layout, initial_q, collateral=True)
    if name == "no-collateral":
        return ObjectQPolicy(layout, initial_q, collateral=False)
    if name == "flat":
        return FlatQPolicy(layout, initial_q)
    if name == "random":
        return RandomPolicy()
    if name == MODEL_BASED:
        raise ConfigError(f"{MODEL_BASED!r} plans in the simulator: build it with "
                          "maggie_hw.runs.registry.policy_factory")
    raise ConfigError(f"unknown policy {name!r} (expected one of {', '.join(ALL_POLICIES)})")
