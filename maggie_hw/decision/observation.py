"""What the decision system perceives of the world at a decision point.

Both the fast simulated lab and the robot stack over CAN hand the decision system this
same record: one state index per object (the external state, eq 5) and the drive values
(from which it computes the inner state itself).
"""

from __future__ import annotations

from dataclasses import dataclass

from maggie_hw.scenario.model import StateVector


@dataclass(frozen=True)
class Observation:
    states: StateVector
    drives: tuple[float, ...]
    time_s: float = 0.0
