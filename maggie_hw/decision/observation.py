"""What the decision system perceives of the world at a decision point.

Both the fast simulated lab and the robot stack over CAN hand the decision system this
same record: one state index per object (the external state, eq 5), the drive values
(from which it computes the inner state itself) and the levels it can read (the battery).
"""

from __future__ import annotations

from dataclasses import dataclass

from maggie_hw.scenario.model import StateVector


@dataclass(frozen=True)
class Observation:
    states: StateVector
    drives: tuple[float, ...]
    time_s: float = 0.0
    levels: tuple[float, ...] = ()     # every level of the scenario, in its order (the battery)


@dataclass(frozen=True)
class Experience:
    """One skill that ran, as the robot lived it: what a model of the world is fitted to."""

    action: int
    before: Observation
    after: Observation
    status: str
    depleted: bool
