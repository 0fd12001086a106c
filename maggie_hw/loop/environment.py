"""The contract between the decision loop and a world (Gymnasium's ``reset`` / ``step``).

The fast simulated lab (``sim.env.SimEnv``) and the robot stack (``robot.env.RobotEnv``)
both fit it. ``step`` returns ``(observation, reward, terminated, truncated, info)`` with
reward = Wb after - Wb before (eq 14); ``info`` always carries the entries of
:class:`StepInfo`. The robot lives on: it never terminates.
"""

from __future__ import annotations

from typing import Any, Protocol, TypedDict

from maggie_hw.decision.observation import Observation
from maggie_hw.vocabulary import PhaseMetrics


class StepInfo(TypedDict, total=False):
    status: str                # one of vocabulary.OUTCOMES
    reason: str                # why it failed, was canceled or rejected ("" on success)
    started_s: float
    ended_s: float
    wb_integral: float         # integral of Wb over the step (exact)
    secure_s: float            # time of the step with Wb >= secure
    duration_s: float
    depleted: bool             # a depletion was counted in this step


class Environment(Protocol):
    """What the loop needs of a world."""

    @property
    def time_s(self) -> float: ...

    def reset(self, seed: Any = None) -> tuple[Observation, dict[str, Any]]: ...

    def step(self, action: int) -> tuple[Observation, float, bool, bool, dict[str, Any]]: ...

    def take_metrics(self) -> PhaseMetrics:
        """The exact metrics since the last call, and a fresh accumulator from now on."""
        ...
