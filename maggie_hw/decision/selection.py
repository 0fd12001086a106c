"""Boltzmann selection over Q-values (eqs 15-16).

P(a) = exp(Q(a)/T) / sum_b exp(Q(b)/T) over the feasible actions; T = delta * |mean Q|
floored at ``floor`` (so equal-zero Q-values still give a defined, uniform choice).
Computed with the maximum subtracted, which leaves eq 15 unchanged but never overflows.
"""

from __future__ import annotations

import math
from collections.abc import Sequence


def temperature(q_values: Sequence[float], delta: float, floor: float) -> float:
    """Eq 16: T = delta * |mean of q_values|, at least ``floor``."""
    mean = sum(q_values) / len(q_values)
    return max(delta * abs(mean), floor)


def _weights(q_values: Sequence[float], t: float) -> list[float]:
    """The numerators of eq 15, each divided by that of the largest Q (so none overflows)."""
    top = max(q_values)
    return [math.exp((q - top) / t) for q in q_values]


def boltzmann_probabilities(q_values: Sequence[float], t: float) -> list[float]:
    """Eq 15 for every entry of ``q_values`` at temperature ``t``."""
    weights = _weights(q_values, t)
    total = sum(weights)
    return [w / total for w in weights]


def boltzmann_choice(q_values: Sequence[float], t: float, u: float) -> int:
    """Index drawn by eq 15, given one uniform number ``u`` in [0, 1): the first whose
    cumulative probability exceeds ``u``."""
    weights = _weights(q_values, t)
    threshold = u * sum(weights)
    acc = 0.0
    for i, w in enumerate(weights):
        acc += w
        if threshold < acc:
            return i
    return len(weights) - 1
