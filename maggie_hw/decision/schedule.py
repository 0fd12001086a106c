"""The learning phases (paper §8.1-8.2): their learning rate and temperature rules.

Explore: alpha holds for the first ``alpha_hold_updates`` updates, then falls linearly to
``alpha_final`` at update ``alpha_final_update`` and stays there; T = delta * |mean Q|.
Exploit: a tiny fixed alpha and a fixed temperature.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from maggie_hw.decision.selection import temperature, temperature_array
from maggie_hw.scenario.model import ExplorePersonality, Personality

PHASES = ("explore", "exploit")


def explore_alpha(update: int, p: ExplorePersonality) -> float:
    """Learning rate of the ``update``-th update (0-based) of the explore phase."""
    if update < p.alpha_hold_updates:
        return p.alpha
    if update >= p.alpha_final_update:
        return p.alpha_final
    span = p.alpha_final_update - p.alpha_hold_updates
    return p.alpha + (p.alpha_final - p.alpha) * (update - p.alpha_hold_updates) / span


@dataclass(frozen=True)
class PhaseRule:
    """How one phase learns and selects."""

    name: str
    hours: float
    delta: float | None         # temperature factor, when T = delta * |mean Q|
    fixed_temperature: float | None
    fixed_alpha: float | None   # None: the explore schedule

    def temperature(self, q_values: Sequence[float] | np.ndarray, floor: float) -> float:
        """The phase's temperature for these Q-values: fixed, or eq 16."""
        if self.fixed_temperature is not None:
            return self.fixed_temperature
        assert self.delta is not None                    # a phase has one or the other
        if isinstance(q_values, np.ndarray):
            return temperature_array(q_values, self.delta, floor)
        return temperature(q_values, self.delta, floor)

    def alpha(self, update: int, personality: Personality) -> float:
        if self.fixed_alpha is not None:
            return self.fixed_alpha
        return explore_alpha(update, personality.explore)


def phase_rules(personality: Personality) -> dict[str, PhaseRule]:
    e, x = personality.explore, personality.exploit
    return {
        "explore": PhaseRule("explore", e.hours, e.delta, None, None),
        "exploit": PhaseRule("exploit", x.hours, None, x.temperature, x.alpha),
    }
