"""Boltzmann selection over Q-values (eqs 15-16).

P(a) = exp(Q(a)/T) / sum_b exp(Q(b)/T) over the feasible actions; T = delta * |mean Q|
floored at ``floor`` (so equal-zero Q-values still give a defined, uniform choice).
Computed with the maximum subtracted, which leaves eq 15 unchanged but never overflows.
The plain functions work on lists (a handful of actions, exactly as the paper's robot);
the ``_array`` ones on numpy arrays, for worlds with hundreds or thousands of actions.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np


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


# -- the same over numpy arrays, for choices among many actions ---------------------------------
def temperature_array(q_values: np.ndarray, delta: float, floor: float) -> float:
    """Eq 16 over an array."""
    return max(delta * abs(float(q_values.mean())), floor)


def _cumulative(q_values: np.ndarray, t: float) -> np.ndarray:
    return np.cumsum(np.exp((q_values - q_values.max()) / t))


def boltzmann_probabilities_array(q_values: np.ndarray, t: float) -> np.ndarray:
    weights = np.exp((q_values - q_values.max()) / t)
    return weights / weights.sum()


def boltzmann_choice_array(q_values: np.ndarray, t: float, u: float) -> int:
    """``boltzmann_choice`` over an array: the first index whose cumulative weight exceeds
    ``u`` times the total."""
    acc = _cumulative(q_values, t)
    return min(int(np.searchsorted(acc, u * acc[-1], side="right")), len(acc) - 1)
