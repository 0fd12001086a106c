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
    observe  every skill that ran is kept as experience; after 5, 10, ... of them and then
             every ``replan_every`` the planner is asked for a new plan from all of it

The acting step is a table look-up; planning is the planner's work, synchronous in the
fast simulator, separate from the control loop on the robot.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from maggie_hw.decision.abstraction import StateAbstraction
from maggie_hw.decision.observation import Experience, Observation
from maggie_hw.decision.policies import MODEL_BASED, Policy
from maggie_hw.scenario.model import ModelBasedPersonality, Scenario


@dataclass
class Plan:
    """Action values per planning state; -inf where the planner has no estimate."""

    q: np.ndarray                       # (abstraction.size, number of actions)
    version: int = 0
    made_at: int = 0                    # experience records it was made from
    notes: dict[str, Any] = field(default_factory=dict)


class Planner(Protocol):
    def plan(self, experience: Sequence[Experience], previous: Plan | None) -> Plan:
        """A plan from the experience so far (``previous`` may be returned unchanged)."""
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

    def __init__(self, scenario: Scenario, planner: Planner, rng: np.random.Generator) -> None:
        self.settings: ModelBasedPersonality = scenario.personality.model_based
        self.abstraction = StateAbstraction(scenario, self.settings.level_bins)
        self.planner = planner
        self.rng = rng
        self.experience: list[Experience] = []
        self.tries = np.zeros(len(scenario.actions), dtype=np.int64)
        self.plan = planner.plan(self.experience, None)         # the prior's plan

    # -- acting ---------------------------------------------------------------------------
    def values(self, inner: int, states: tuple[int, ...], feasible: Sequence[int]) -> list[float]:
        """Not used to choose (see ``choose``); the plan has no value without the drives."""
        return [0.0] * len(feasible)

    def choose(self, obs: Observation, feasible: Sequence[int], exploring: bool) -> tuple[int, list[float]]:
        """(index into ``feasible``, the plan's values of the feasible actions)."""
        q = self.plan.q[self.abstraction.key(obs), list(feasible)]
        if exploring and self.settings.explore_tries:
            tries = self.tries[list(feasible)]
            if tries.min() < self.settings.explore_tries:
                least = np.flatnonzero(tries == tries.min())
                return int(least[np.argmax(q[least])]), q.tolist()
        known = np.isfinite(q)
        if not known.any():                                        # a state no plan reached
            return int(self.rng.integers(len(feasible))), q.tolist()
        return int(np.argmax(np.where(known, q, -np.inf))), q.tolist()

    # -- learning -------------------------------------------------------------------------
    def observe(self, record: Experience) -> None:
        self.experience.append(record)
        self.tries[record.action] += 1
        if replan_due(len(self.experience), self.settings.replan_every):
            self.plan = self.planner.plan(self.experience, self.plan)

    def learn(self, action: int, inner: int, states: tuple[int, ...], reward: float,
              inner_next: int, states_next: tuple[int, ...], alpha: float,
              gamma: float) -> tuple[float, float]:
        """No table update: the experience is kept by ``observe``."""
        return 0.0, 0.0
