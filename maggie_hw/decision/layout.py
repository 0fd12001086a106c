"""Index bookkeeping shared by every Q-table: which actions are feasible where.

The paper never selects an impossible action and takes max over an object's *possible*
actions; this module answers "which actions are feasible" once per state and caches it,
so that neither selection nor the update ever touches an infeasible entry.
"""

from __future__ import annotations

from functools import lru_cache

from maggie_hw.scenario.model import Scenario, StateVector


class ActionLayout:
    def __init__(self, scenario: Scenario) -> None:
        self.scenario = scenario
        self.n_inner = len(scenario.inner_states)
        self.n_states = tuple(len(o.states) for o in scenario.objects)
        self.n_local = tuple(len(o.actions) for o in scenario.objects)
        self.n_actions = len(scenario.actions)
        self.action_obj = tuple(a.obj for a in scenario.actions)
        self.action_local = tuple(a.local for a in scenario.actions)
        # local_feasible[obj][state] -> local action indices feasible there
        self.local_feasible = tuple(
            tuple(tuple(scenario.actions[g].local for g in o.actions
                        if s in scenario.actions[g].from_states)
                  for s in range(len(o.states)))
            for o in scenario.objects)
        radix = []
        acc = 1
        for n in reversed(self.n_states):
            radix.append(acc)
            acc *= n
        self.joint_radix = tuple(reversed(radix))
        self.n_joint = acc
        self.feasible = lru_cache(maxsize=None)(self._feasible)

    def _feasible(self, states: StateVector) -> tuple[int, ...]:
        """Global indices of the actions feasible in ``states`` (cached per state vector)."""
        return tuple(a.index for a in self.scenario.actions if states[a.obj] in a.from_states)

    def joint_index(self, states: StateVector) -> int:
        """Index of a full state vector in the product of object states (flat Q-learning)."""
        return sum(s * r for s, r in zip(states, self.joint_radix))
