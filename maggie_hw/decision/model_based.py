"""``model-based``: act on a plan made in the simulator from the world's numbers as measured.

Not the paper's algorithm. The scenario file gives the world's structure (objects, states,
actions, drives, effects) and a first guess of its numbers (durations, rates, how long a
CD lasts); what the robot lives through measures the real ones. A planner (outside this
package: it runs the simulator) turns the estimated numbers into a plan — for each coarse
planning state (object states, drive and level bins, ``decision.abstraction``) the value of
each action for the time the robot will spend in the secure area. This policy only acts:

    choose   explore phase: an action tried fewer than ``explore_tries`` times, if one is
             feasible (exploration by counts, not by a temperature); otherwise, and always
             when exploiting, the plan's best feasible action in the current planning state
    observe  every skill that ran is handed to the planner, which keeps what it shows of the
             world's numbers; after 5, 10, ... of them and then every ``replan_every`` the
             planner is asked for a new plan from all it knows

Only what can matter is planned over and chosen from: the planner names the objects
(``scenario.structure.relevant_objects``) and the actions its plans value. An action of an
object no drive, level or stimulus depends on — one lamp of a thousand — only lets time
pass; it is neither explored nor chosen, so a world of many such objects costs exploration
and planning nothing.

The acting step is a table look-up; planning is the planner's work, synchronous in the
fast simulator, separate from the control loop on the robot.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from maggie_hw.decision.abstraction import StateAbstraction
from maggie_hw.decision.layout import Actions
from maggie_hw.decision.observation import Experience, Observation
from maggie_hw.decision.policies import MODEL_BASED, Policy
from maggie_hw.decision.qtables import file_header, read_tables_file, write_tables_file
from maggie_hw.errors import StateFileError
from maggie_hw.scenario.model import ModelBasedPersonality, Scenario


@dataclass
class Plan:
    """Action values in the planning states a plan reached; -inf where it has no estimate.

    Stored sparsely: a planning state's key (an integer that may be far beyond 64 bits in a
    world of many objects) maps to a row; the columns are the planner's actions."""

    q: np.ndarray                       # (planning states reached, planned actions)
    index: dict[int, int]               # planning-state key -> row of q
    version: int = 0
    made_at: int = 0                    # experience records it was made from
    notes: dict[str, Any] = field(default_factory=dict)

    def values(self, key: int, columns: np.ndarray | Sequence[int]) -> np.ndarray:
        row = self.index.get(key)
        if row is None:
            return np.full(len(columns), -np.inf)
        return self.q[row, columns]


PLAN_KIND = "model-based"


def save_plan(plan: Plan, scenario: Scenario, actions: Sequence[int], path: str | Path,
              extra: dict[str, Any] | None = None, mode: int | None = None) -> None:
    """Write ``plan`` (its columns the scenario's ``actions``) as a tables file: the keys as
    decimal text (they may exceed 64 bits), the values, and the actions by name."""
    write_tables_file(path, file_header(scenario, PLAN_KIND, {"plan_version": plan.version,
                                                             **(extra or {})}),
                      plan_arrays(plan, scenario, actions), mode)


def plan_arrays(plan: Plan, scenario: Scenario, actions: Sequence[int]) -> dict[str, np.ndarray]:
    """The arrays a plan file holds: the keys as decimal text (they may exceed 64 bits), the
    values, and the actions by name."""
    keys = sorted(plan.index, key=plan.index.__getitem__)
    return {"plan_keys": np.array([str(k) for k in keys], dtype=np.str_),
            "plan_q": plan.q, "plan_actions": np.array([scenario.actions[a].name for a in actions],
                                                       dtype=np.str_)}


def load_plan(scenario: Scenario, actions: Sequence[int], path: str | Path,
              data: bytes | None = None) -> tuple[Plan, dict[str, Any]]:
    """A plan written by ``save_plan`` for a scenario of this one's structure (its numbers
    may differ: a plan made on the prior starts a robot in the world), and its header;
    ``data``: the file's bytes, if already read."""
    header, arrays = read_tables_file(path, PLAN_KIND, scenario, numbers_may_differ=True, data=data)
    return plan_of(scenario, actions, path, arrays), header


def plan_of(scenario: Scenario, actions: Sequence[int], path: str | Path,
            arrays: dict[str, np.ndarray]) -> Plan:
    """The plan the arrays of a plan file at ``path`` hold (``plan_arrays``'), checked."""
    names = [scenario.actions[a].name for a in actions]
    try:
        keys = [int(k) for k in arrays["plan_keys"].tolist()]
        q = np.asarray(arrays["plan_q"], dtype=float)
        stored = arrays["plan_actions"].tolist()
    except (KeyError, ValueError) as exc:
        raise StateFileError(f"{path}: not a model-based plan ({exc})") from None
    if stored != names:
        raise StateFileError(f"{path}: a plan over actions {stored}, this robot plans over {names}")
    if q.shape != (len(keys), len(names)) or np.isnan(q).any() or np.isposinf(q).any():
        raise StateFileError(f"{path}: plan values of shape {q.shape} or not numbers; expected "
                             f"({len(keys)}, {len(names)})")
    return Plan(q, {k: i for i, k in enumerate(keys)}, version=0)


def empty_plan(actions: int) -> Plan:
    """A plan that values nothing: the policy chooses at random among the planned actions
    (until a planner that works in the background hands it a first plan)."""
    return Plan(np.zeros((0, actions)), {})


class Planner(Protocol):
    planned_objects: tuple[int, ...]    # the objects its planning states are made of
    planned_actions: tuple[int, ...]    # the actions its plans value, in column order

    def observe(self, record: Experience) -> None:
        """One more skill the robot lived, sorted into what the planner knows of the world."""
        ...

    def plan(self, previous: Plan | None) -> Plan:
        """A plan from every skill observed so far (``previous`` may be returned unchanged)."""
        ...

    def state(self) -> dict[str, Any]:
        """What it knows of the world, JSON-ready (a robot's snapshot keeps it)."""
        ...

    def restore(self, state: dict[str, Any]) -> None:
        """Know what ``state`` (of ``state()``) says, as if it had observed every skill again."""
        ...


def replan_due(records: int, every: int) -> bool:
    """After 5, 10, 20, ... records while that is sooner than ``every``, then every ``every``:
    the first observations move the estimates most."""
    k = 5
    while k < every:
        if records == k:
            return True
        k *= 2
    return records % every == 0


class ModelBasedPolicy(Policy):
    name = MODEL_BASED
    tables = None                       # no Q-tables of the paper's kind

    def __init__(self, scenario: Scenario, planner: Planner, rng: np.random.Generator,
                 plan: Plan | None = None) -> None:
        self.settings: ModelBasedPersonality = scenario.personality.model_based
        self.abstraction = StateAbstraction(scenario, self.settings.level_bins,
                                            objects=planner.planned_objects)
        self.planner = planner
        self.rng = rng
        self.records = 0                    # skills observed over the robot's life
        self.last: Experience | None = None  # the latest of them (its journal line carries it)
        self.tries = np.zeros(len(scenario.actions), dtype=np.int64)
        # column of each action in the plans (-1: not planned over, never chosen)
        self.column = np.full(len(scenario.actions), -1, dtype=np.int64)
        self.column[list(planner.planned_actions)] = np.arange(len(planner.planned_actions))
        # the prior's plan, unless one is given (made in the simulator beforehand)
        self.plan = planner.plan(None) if plan is None else plan

    # -- acting ---------------------------------------------------------------------------
    def values(self, inner: int, states: tuple[int, ...], feasible: Sequence[int]) -> list[float]:
        """Not used to choose (see ``choose``); the plan has no value without the drives."""
        return [0.0] * len(feasible)

    def choose(self, obs: Observation, feasible: Actions, exploring: bool) -> tuple[int, list[float]]:
        """(index into ``feasible``, the plan's values of the feasible actions: -inf for
        those it does not plan over)."""
        actions = np.asarray(feasible, dtype=np.int64)
        columns = self.column[actions]
        planned = np.flatnonzero(columns >= 0)
        if not len(planned):                                       # nothing here matters
            return int(self.rng.integers(len(actions))), [-np.inf] * len(actions)
        q = np.full(len(actions), -np.inf)
        q[planned] = self.plan.values(self.abstraction.key(obs), columns[planned])
        if exploring and self.settings.explore_tries:
            tries = self.tries[actions[planned]]
            if tries.min() < self.settings.explore_tries:
                least = planned[tries == tries.min()]
                return int(least[np.argmax(q[least])]), q.tolist()
        known = np.isfinite(q)
        if not known.any():                                        # a state no plan reached
            return int(planned[self.rng.integers(len(planned))]), q.tolist()
        return int(np.argmax(q)), q.tolist()

    # -- learning -------------------------------------------------------------------------
    def observe(self, record: Experience) -> None:
        self.remember(record)
        if replan_due(self.records, self.settings.replan_every):
            self.plan = self.planner.plan(self.plan)

    def remember(self, record: Experience) -> None:
        """Keep ``record`` without planning (a service replaying its journal): the planner
        sorts it into what it knows; the policy counts it."""
        self.records += 1
        self.tries[record.action] += 1
        self.last = record
        self.planner.observe(record)

    def memory(self) -> dict[str, Any]:
        """What the policy has learned besides its plan, JSON-ready: its counts and what its
        planner knows of the world (a robot's snapshot keeps it)."""
        return {"records": self.records, "tries": self.tries.tolist(), "planner": self.planner.state()}

    def recall(self, memory: dict[str, Any]) -> None:
        """Hold what ``memory`` (of ``memory()``) says."""
        tries = np.asarray(memory["tries"], dtype=np.int64)
        if tries.shape != self.tries.shape:
            raise ValueError(f"counts of {len(tries)} actions, the scenario has {len(self.tries)}")
        self.records, self.tries = int(memory["records"]), tries
        self.planner.restore(memory["planner"])

    def learn(self, action: int, inner: int, states: tuple[int, ...], reward: float,
              inner_next: int, states_next: tuple[int, ...], alpha: float,
              gamma: float) -> tuple[float, float]:
        """No table update: the experience is kept by ``observe``."""
        return 0.0, 0.0
