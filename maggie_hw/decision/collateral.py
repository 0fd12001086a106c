"""Eq 11's collateral sum kept up to date, so an update costs what changed, not the world.

``oql_value`` walks every object twice per update: at 1,000 objects that is most of a
decision. Yet from one update to the next only a few terms of the sum change — the objects
whose state changed during the skill, the one entry the update wrote, and, when the
dominant motivation switches, the inner state the maxima are read in. So this keeps, for
the state vector last seen and for every inner state x,

    best[m][x, s]  = max over the feasible actions of Q_m(x, s, .)     (0 with none)
    total[x]       = sum over all objects m of best[m][x, s_m]          (exactly, see below)

and an update reads eq 10 as  best_i(x', s'_i) + (total'[x'] - best_i(x', s'_i))
- (total[x] - best_i(x, s_i)). The totals are exact integers (``learning.exact``), so they
do not drift however long they are kept, and the value equals ``oql_value``'s bit for bit.
"""

from __future__ import annotations

import numpy as np

from maggie_hw.decision.layout import changed_objects
from maggie_hw.decision.learning import exact, q_update, rounded
from maggie_hw.decision.qtables import ObjectQTables
from maggie_hw.scenario.model import StateVector


class CollateralSums:
    def __init__(self, tables: ObjectQTables) -> None:
        self.tables = tables
        layout = tables.layout
        self.layout = layout
        self.n_inner = layout.n_inner
        self._feasible_locals = [[np.array(f, dtype=np.int64) for f in per_obj]
                                 for per_obj in layout.local_feasible]
        self.version = -1
        self.states: StateVector | None = None
        self.best: list[np.ndarray] = []
        self.total: list[int] = []

    # -- keeping up -----------------------------------------------------------------------
    def _rebuild(self) -> None:
        self.best = []
        for m, table in enumerate(self.tables.tables):
            b = np.zeros(table.shape[:2])
            for s, locals_ in enumerate(self._feasible_locals[m]):
                if len(locals_):
                    b[:, s] = table[:, s, locals_].max(axis=1)
            self.best.append(b)
        self.version = self.tables.version
        self.states = None

    def sync(self, states: StateVector) -> None:
        """Make the totals those of ``states`` (and of the tables as they are now)."""
        if self.version != self.tables.version:
            self._rebuild()
        if self.states is None:
            self.total = [sum(exact(float(self.best[m][x, s])) for m, s in enumerate(states))
                          for x in range(self.n_inner)]
        else:
            self.total = self._moved(self.total, self.states, states)
        self.states = states

    def _moved(self, total: list[int], before: StateVector, after: StateVector) -> list[int]:
        out = list(total)
        for m in changed_objects(before, after):
            b = self.best[m]
            s0, s1 = before[m], after[m]
            for x in range(self.n_inner):
                out[x] += exact(float(b[x, s1])) - exact(float(b[x, s0]))
        return out

    # -- the update -------------------------------------------------------------------------
    def update(self, action: int, inner: int, states: StateVector, reward: float, inner_next: int,
               states_next: StateVector, alpha: float, gamma: float) -> tuple[float, float]:
        """``oql_update`` with the collateral sum (same numbers); returns (Q before, Q after)."""
        self.sync(states)
        layout = self.layout
        obj, local = layout.action_obj[action], layout.action_local[action]
        s_i, s_next_i = states[obj], states_next[obj]
        total_next = self._moved(self.total, states, states_next)
        b_obj = self.best[obj]
        b_next = float(b_obj[inner_next, s_next_i])
        b_now = float(b_obj[inner, s_i])
        collateral = (total_next[inner_next] - exact(b_next)) - (self.total[inner] - exact(b_now))
        value = b_next + rounded(collateral)
        table = self.tables.tables[obj]
        before = float(table[inner, s_i, local])
        after = q_update(before, reward, value, alpha, gamma)
        table[inner, s_i, local] = after
        locals_ = self._feasible_locals[obj][s_i]
        new_best = float(table[inner, s_i, locals_].max()) if len(locals_) else 0.0
        if new_best != b_now:
            b_obj[inner, s_i] = new_best
            if s_next_i == s_i:                    # the entry counts in the totals of s'
                total_next[inner] += exact(new_best) - exact(b_now)
        self.total, self.states = total_next, states_next
        return before, after
