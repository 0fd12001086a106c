"""Index bookkeeping shared by every Q-table: which actions are feasible where.

The paper never selects an impossible action and takes max over an object's *possible*
actions; this module answers "which actions are feasible" and keeps the answer, so that
neither selection nor the update ever touches an infeasible entry. In a small world the
answer is cached per state vector; in a large one (more than ``SMALL_WORLD`` objects) a
:class:`FeasibleTracker` keeps the feasible set of the last state vector and moves it by
the objects that changed, so a decision costs what changed, not the size of the world.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from functools import cached_property, lru_cache
from itertools import compress
from operator import ne

import numpy as np

from maggie_hw.scenario.model import Scenario, StateVector

Actions = Sequence[int] | np.ndarray   # action indices: a tuple, or an array in a large world

SMALL_WORLD = 64            # objects; beyond this, no per-state-vector cache (its keys grow with N)
SMALL_CHOICE = 64           # feasible actions; beyond this, selection works on numpy arrays


class ActionLayout:
    def __init__(self, scenario: Scenario) -> None:
        self.scenario = scenario
        self.n_inner = len(scenario.inner_states)
        self.n_states = tuple(len(o.states) for o in scenario.objects)
        self.n_local = tuple(len(o.actions) for o in scenario.objects)
        self.n_actions = len(scenario.actions)
        self.action_obj = tuple(a.obj for a in scenario.actions)
        self.action_local = tuple(a.local for a in scenario.actions)
        self._from = tuple(a.from_states for a in scenario.actions)
        # local_feasible[obj][state] -> local action indices feasible there
        self.local_feasible = tuple(
            tuple(tuple(scenario.actions[g].local for g in o.actions
                        if s in scenario.actions[g].from_states)
                  for s in range(len(o.states)))
            for o in scenario.objects)
        # global_feasible[obj][state] -> global action indices feasible there
        self.global_feasible = tuple(
            tuple(np.array([g for g in o.actions if s in scenario.actions[g].from_states], dtype=np.int64)
                  for s in range(len(o.states)))
            for o in scenario.objects)
        self.n_joint = math.prod(self.n_states)        # the product state's size (flat tables)
        self.large = len(scenario.objects) > SMALL_WORLD or self.n_actions > SMALL_CHOICE
        self.feasible = (self._feasible if len(scenario.objects) > SMALL_WORLD
                         else lru_cache(maxsize=None)(self._feasible))

    def _feasible(self, states: StateVector) -> tuple[int, ...]:
        """Global indices of the actions feasible in ``states``."""
        return tuple(a.index for a in self.scenario.actions if states[a.obj] in a.from_states)

    def is_feasible(self, action: int, states: StateVector) -> bool:
        return states[self.action_obj[action]] in self._from[action]

    @cached_property
    def joint_radix(self) -> tuple[int, ...]:
        """Place values of the object states in the product state (only a dense flat table
        needs them: with thousands of objects they are numbers of thousands of digits)."""
        radix = []
        acc = 1
        for n in reversed(self.n_states):
            radix.append(acc)
            acc *= n
        return tuple(reversed(radix))

    def joint_index(self, states: StateVector) -> int:
        """Index of a full state vector in the product of object states (flat Q-learning)."""
        return sum(s * r for s, r in zip(states, self.joint_radix))


COMPARE_BLOCK = 256


_last_compared: tuple = (None, None, ())    # (before, after, changed) of the last call


def changed_objects(before: StateVector, after: StateVector) -> tuple[int, ...]:
    """The objects whose state differs. A step changes a few objects of many: blocks of
    the two vectors are compared whole (in C), and only a block that differs element-wise.
    The feasible set, the values and the collateral sums all ask about the same pair of
    observations, so the last answer is kept (by identity: state vectors are tuples)."""
    global _last_compared
    if before is after:
        return ()
    last = _last_compared                       # one read: safe across threads
    if before is last[0] and after is last[1]:
        return last[2]
    n = len(before)
    if n <= COMPARE_BLOCK:
        changed = tuple(compress(range(n), map(ne, before, after)))
    else:
        found: list[int] = []
        for lo in range(0, n, COMPARE_BLOCK):
            a, b = before[lo:lo + COMPARE_BLOCK], after[lo:lo + COMPARE_BLOCK]
            if a != b:
                found.extend(compress(range(lo, lo + len(a)), map(ne, a, b)))
        changed = tuple(found)
    _last_compared = (before, after, changed)
    return changed


class FeasibleTracker:
    """The feasible actions of the last state vector seen, as a sorted numpy array."""

    def __init__(self, layout: ActionLayout) -> None:
        self.layout = layout
        self.states: StateVector | None = None
        self.mask = np.zeros(layout.n_actions, dtype=bool)
        self._array: np.ndarray | None = None

    def array(self, states: StateVector) -> np.ndarray:
        gf = self.layout.global_feasible
        if self.states is None:
            self.mask[:] = False
            for m, s in enumerate(states):
                self.mask[gf[m][s]] = True
            self._array = None
        else:
            changed = changed_objects(self.states, states)
            for m in changed:
                self.mask[gf[m][self.states[m]]] = False
            for m in changed:
                self.mask[gf[m][states[m]]] = True
            if changed:
                self._array = None
        self.states = states
        if self._array is None:
            self._array = np.flatnonzero(self.mask)
        return self._array
