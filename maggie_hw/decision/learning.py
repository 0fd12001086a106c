"""The learning updates: Object Q-Learning (eqs 9-11) and, as a baseline, plain Q-learning.

Object Q-Learning, after action a of object i took the robot from (inner, s) to (inner', s'):

    V_i(s') = max_a Q_i(inner', s'_i, a)
              + sum_{m != i} [ max_a Q_m(inner', s'_m, a) - max_a Q_m(inner, s_m, a) ]   (10, 11)
    Q_i(inner, s_i, a) <- (1 - alpha) Q_i(inner, s_i, a) + alpha (r + gamma V_i(s'))     (9)

The first terms use the inner state after the action, the subtracted ones the inner state
before it, so a collateral term can be non-zero for an object whose own state did not
change. Without the collateral sum, and with a single object, this is eq 1-2 exactly.

The collateral sum is computed exactly (every term as an integer multiple of 2^-1074, the
smallest double) and rounded once. An exact sum does not depend on the order of its terms,
so :class:`~maggie_hw.decision.collateral.CollateralSums`, which keeps the sums up to date
instead of walking every object, gives the very same numbers as ``oql_value`` here, bit for
bit — what a journal's replay relies on.
"""

from __future__ import annotations

from maggie_hw.decision.qtables import FlatQTable, ObjectQTables
from maggie_hw.scenario.model import StateVector

ULP_BITS = 1074
_ONE = 1 << ULP_BITS


def exact(x: float) -> int:
    """``x`` as an integer number of 2^-1074 (exact for every finite double)."""
    n, d = x.as_integer_ratio()
    return n << (ULP_BITS + 1 - d.bit_length())


def rounded(n: int) -> float:
    """The double nearest to ``n`` x 2^-1074 (Python's int division rounds correctly)."""
    return n / _ONE


def q_update(q: float, reward: float, value_next: float, alpha: float, gamma: float) -> float:
    """Eq 1 / eq 9: the blended new estimate."""
    return (1.0 - alpha) * q + alpha * (reward + gamma * value_next)


def oql_value(tables: ObjectQTables, obj: int, inner: int, states: StateVector,
              inner_next: int, states_next: StateVector, collateral: bool = True) -> float:
    """Eq 10: V_i(s') with the collateral sum of eq 11 (or without it)."""
    value = tables.best(obj, inner_next, states_next[obj])
    if collateral:
        total = 0
        for m in range(len(states)):
            if m != obj:
                total += exact(tables.best(m, inner_next, states_next[m])) - \
                    exact(tables.best(m, inner, states[m]))
        value += rounded(total)
    return value


def oql_update(tables: ObjectQTables, action: int, inner: int, states: StateVector, reward: float,
               inner_next: int, states_next: StateVector, alpha: float, gamma: float,
               collateral: bool = True) -> tuple[float, float]:
    """Apply eq 9 for ``action`` in place; returns (Q before, Q after)."""
    layout = tables.layout
    obj = layout.action_obj[action]
    idx = (inner, states[obj], layout.action_local[action])
    table = tables.tables[obj]
    before = float(table[idx])
    v = oql_value(tables, obj, inner, states, inner_next, states_next, collateral)
    after = q_update(before, reward, v, alpha, gamma)
    table[idx] = after
    tables.changed()
    return before, after


def flat_update(table: FlatQTable, action: int, inner: int, states: StateVector, reward: float,
                inner_next: int, states_next: StateVector, alpha: float, gamma: float) -> tuple[float, float]:
    """Eqs 1-2 over the full product state, in place; returns (Q before, Q after)."""
    before = table.get(inner, states, action)
    after = q_update(before, reward, table.best(inner_next, states_next), alpha, gamma)
    table.set(inner, states, action, after)
    return before, after
