"""Wellbeing (eq 13) and the reward of an action (eq 14).

Wb = Wb_ideal - sum_i alpha_i * D_i; the reward of an action is Wb after it minus Wb
before it, so an action is good exactly when the drives are lower after it.
"""

from __future__ import annotations

from collections.abc import Sequence

from maggie_hw.scenario.model import Scenario


class Wellbeing:
    def __init__(self, ideal: float, weights: Sequence[float], secure: float) -> None:
        self.ideal = ideal
        self.weights = tuple(weights)
        self.secure = secure

    @classmethod
    def of(cls, scenario: Scenario) -> Wellbeing:
        return cls(scenario.wellbeing_ideal, [d.weight for d in scenario.drives], scenario.secure)

    def value(self, drives: Sequence[float]) -> float:
        """Eq 13."""
        total = self.ideal
        for w, d in zip(self.weights, drives):
            total -= w * d
        return total

    def reward(self, before: Sequence[float], after: Sequence[float]) -> float:
        """Eq 14: the change of wellbeing over an action."""
        return self.value(after) - self.value(before)
