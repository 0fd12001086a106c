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

from maggie_hw.decision.layout import ActionLayout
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

    def choose(self, obs: Observation, feasible: Sequence[int],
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


class ObjectQPolicy(Policy):
    tables: ObjectQTables

    def __init__(self, layout: ActionLayout, initial_q: float, collateral: bool = True) -> None:
        self.name = "oql" if collateral else "no-collateral"
        self.collateral = collateral
        self.tables = ObjectQTables(layout, initial_q)
        self._obj = layout.action_obj
        self._local = layout.action_local

    def values(self, inner: int, states: StateVector, feasible: Sequence[int]) -> list[float]:
        tables, obj, local = self.tables.tables, self._obj, self._local
        return [float(tables[obj[a]][inner, states[obj[a]], local[a]]) for a in feasible]

    def learn(self, action, inner, states, reward, inner_next, states_next, alpha, gamma):
        return oql_update(self.tables, action, inner, states, reward, inner_next, states_next,
                          alpha, gamma, self.collateral)


class FlatQPolicy(Policy):
    name = "flat"
    tables: FlatQTable

    def __init__(self, layout: ActionLayout, initial_q: float) -> None:
        self.tables = FlatQTable(layout, initial_q)

    def values(self, inner: int, states: StateVector, feasible: Sequence[int]) -> list[float]:
        row = self.tables.table[inner, self.tables.layout.joint_index(states)]
        return [float(row[a]) for a in feasible]

    def learn(self, action, inner, states, reward, inner_next, states_next, alpha, gamma):
        return flat_update(self.tables, action, inner, states, reward, inner_next, states_next,
                           alpha, gamma)


class RandomPolicy(Policy):
    """Uniform over the feasible actions; learns nothing."""

    name = "random"
    tables = None

    def values(self, inner: int, states: StateVector, feasible: Sequence[int]) -> list[float]:
        return [0.0] * len(feasible)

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
                          "maggie_hw.planning.policies.policy_factory")
    raise ConfigError(f"unknown policy {name!r} (expected one of {', '.join(ALL_POLICIES)})")
