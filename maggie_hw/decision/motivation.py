"""Motivations (eq 12) and the dominant motivation, which is the robot's inner state.

M_i = D_i + w_i when D_i >= L_d, else 0, where w_i sums the external stimuli active in the
current object states. The dominant motivation is the highest M_i > 0; ties go to the
earliest motivation of the scenario's order; with every M_i = 0 the inner state is "none".
Inner state indices: 0 = none, 1 + i = motivation i.
"""

from __future__ import annotations

from collections.abc import Sequence

from maggie_hw.scenario.model import Scenario

NONE = 0


class MotivationModel:
    """Eq 12 for one scenario, precompiled to index lookups."""

    def __init__(self, scenario: Scenario) -> None:
        self.activation = scenario.activation
        drive_of = {d.motivation: i for i, d in enumerate(scenario.drives)}
        self.drive_of = tuple(drive_of[m] for m in range(len(scenario.motivations)))
        self.stimuli = tuple((s.motivation, s.when, s.value) for s in scenario.stimuli)

    def stimuli_values(self, states: Sequence[int]) -> list[float]:
        """w_i: the sum of stimuli for each motivation whose condition holds in ``states``."""
        w = [0.0] * len(self.drive_of)
        for m, cond, value in self.stimuli:
            if cond.holds(states):
                w[m] += value
        return w

    def motivations(self, drives: Sequence[float], states: Sequence[int]) -> list[float]:
        """Eq 12 for every motivation, in scenario order."""
        w = self.stimuli_values(states)
        out = []
        for m, d in enumerate(self.drive_of):
            value = drives[d]
            out.append(value + w[m] if value >= self.activation else 0.0)
        return out

    def dominant(self, drives: Sequence[float], states: Sequence[int]) -> int:
        """The inner state: 1 + index of the strongest positive motivation, or NONE."""
        return dominant_of(self.motivations(drives, states))


def dominant_of(motivations: Sequence[float]) -> int:
    """1 + index of the highest motivation > 0 (earliest wins ties), or NONE (0)."""
    best, best_value = NONE, 0.0
    for i, m in enumerate(motivations):
        if m > best_value:
            best, best_value = i + 1, m
    return best
