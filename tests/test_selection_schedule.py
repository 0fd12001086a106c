"""Eqs 15-16 (Boltzmann, temperature) and the alpha schedule of §8.1."""

import math

import numpy as np
import pytest

from maggie_hw.decision.schedule import explore_alpha, phase_rules
from maggie_hw.decision.selection import boltzmann_choice, boltzmann_probabilities, temperature
from maggie_hw.scenario.model import ExplorePersonality


def test_eq16_temperature():
    assert temperature([1.0, 2.0, 3.0], delta=10.0, floor=0.01) == 20.0
    # |mean| of negative values: 10 * |-3|
    assert temperature([-2.0, -4.0], delta=10.0, floor=0.01) == 30.0
    # mean 0: the floor keeps T defined
    assert temperature([1.0, -1.0], delta=10.0, floor=0.01) == 0.01


def test_eq15_probabilities_by_hand():
    # T = 20: weights e^0.05, e^0.10, e^0.15 = 1.051271, 1.105171, 1.161834 (sum 3.318276)
    p = boltzmann_probabilities([1.0, 2.0, 3.0], 20.0)
    assert p == pytest.approx([0.316812, 0.333055, 0.350132], abs=1e-6)
    assert sum(p) == pytest.approx(1.0)
    # a huge Q does not overflow: the maximum is subtracted first
    assert boltzmann_probabilities([1000.0, 0.0], 0.01) == [1.0, 0.0]


def test_boltzmann_choice_draws_by_eq15():
    """u in [0, 1) picks the first action whose cumulative eq-15 probability exceeds it."""
    q, t = [1.0, 2.0, 2.5, 0.0], 0.7
    p = np.array([math.exp(v / t) for v in q])
    cum = np.cumsum(p / p.sum())
    lower = np.concatenate(([0.0], cum[:-1]))
    for i in range(len(q)):
        assert boltzmann_choice(q, t, lower[i] + 1e-9) == i                # its bracket opens
        assert boltzmann_choice(q, t, (lower[i] + cum[i]) / 2) == i
        assert boltzmann_choice(q, t, cum[i] - 1e-9) == i                  # ... and closes
    assert boltzmann_choice(q, t, 0.999999999) == len(q) - 1


def test_boltzmann_choice_edges():
    assert boltzmann_choice([0.0, 0.0], 1.0, 0.0) == 0
    assert boltzmann_choice([0.0, 0.0], 1.0, 0.4999) == 0
    assert boltzmann_choice([0.0, 0.0], 1.0, 0.5001) == 1
    assert boltzmann_choice([0.0, 0.0], 1.0, 0.9999999) == 1


@pytest.mark.parametrize("update, alpha", [(0, 0.3), (199, 0.3), (200, 0.3), (250, 0.215),
                                           (300, 0.13), (1000, 0.13)])
def test_explore_alpha_schedule(update, alpha):
    assert explore_alpha(update, ExplorePersonality()) == pytest.approx(alpha, abs=1e-12)


def test_exploit_rules(lab):
    rules = phase_rules(lab.personality)
    assert rules["exploit"].alpha(0, lab.personality) == 0.0001
    assert rules["exploit"].alpha(5000, lab.personality) == 0.0001
    assert rules["exploit"].fixed_temperature == 2.0
    assert rules["explore"].delta == 10.0 and rules["explore"].fixed_temperature is None
