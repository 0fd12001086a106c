"""The words every part of the robot shares: how a skill run ends, what a phase measures, and
how one run seed becomes the run's independent random streams.

Nothing here knows a CAN frame or a scenario; the simulator, the robot stack, the object
machines, the estimator and the protocol all speak it.

*Outcomes.* The names follow ROS 2 actions (``docs/architecture.md``). A run that *ran* —
succeeded, or failed by its own error or a deadline — is learned from: the robot learns from
failures through the change of wellbeing. One that was rejected (infeasible) or canceled
(operator, e-stop) never ran to an outcome of its own and is not; nor is one that failed
because the robot's own infrastructure failed (a board lost or restarted, a command not
acknowledged or refused by a board, the bus down): that is no experience of the world. The
environment says so with ``info["infrastructure"]``.

*Metrics* (Table 3) are integrated exactly over time, the same for every world. Between two
breakpoints of the world (a saturation, a rate change, an event) every drive, and so the
wellbeing, is linear in time; the integral of a linear piece is exact by the trapezoid, and
the time it spends at or above the secure line is exact by its crossing.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

# -- outcomes ---------------------------------------------------------------------------------
SUCCEEDED = "succeeded"
FAILED = "failed"
CANCELED = "canceled"
REJECTED = "rejected"

OUTCOMES = (SUCCEEDED, FAILED, CANCELED, REJECTED)
LEARNED_FROM = frozenset({SUCCEEDED, FAILED})

INFRASTRUCTURE = "infrastructure"      # info key: the failure was the robot's, not the world's


def learned_from(info: dict[str, Any]) -> bool:
    """Whether the step ``info`` describes is experience of the world to learn from."""
    return info.get("status") in LEARNED_FROM and not info.get(INFRASTRUCTURE, False)


# -- metrics ----------------------------------------------------------------------------------
def secure_time(w0: float, w1: float, h: float, secure: float) -> float:
    """Time within a linear piece from w0 to w1 of length h spent with Wb >= secure."""
    above0, above1 = w0 >= secure, w1 >= secure
    if above0 and above1:
        return h
    if not above0 and not above1:
        return 0.0
    if above0:
        return h * (w0 - secure) / (w0 - w1)
    return h * (w1 - secure) / (w1 - w0)


@dataclass
class PhaseMetrics:
    """Integrals of one phase; the means are derived, never stored."""

    duration_s: float = 0.0
    wellbeing_integral: float = 0.0
    secure_s: float = 0.0
    depletions: int = 0
    decisions: int = 0

    def add_piece(self, w0: float, w1: float, h: float, secure: float) -> None:
        self.duration_s += h
        self.wellbeing_integral += 0.5 * (w0 + w1) * h
        self.secure_s += secure_time(w0, w1, h, secure)

    @property
    def wellbeing_mean(self) -> float:
        return self.wellbeing_integral / self.duration_s if self.duration_s else float("nan")

    @property
    def secure_fraction(self) -> float:
        return self.secure_s / self.duration_s if self.duration_s else float("nan")

    def mark(self) -> PhaseMetrics:
        """A copy of the integrals now, to measure one step against with ``since`` (built
        field by field: this is on the fast simulator's path, once per step)."""
        return PhaseMetrics(self.duration_s, self.wellbeing_integral, self.secure_s,
                            self.depletions, self.decisions)

    def since(self, mark: PhaseMetrics) -> dict[str, float | bool]:
        """What one step added since ``mark``: the entries every environment's ``info`` carries."""
        return {"wb_integral": self.wellbeing_integral - mark.wellbeing_integral,
                "secure_s": self.secure_s - mark.secure_s,
                "duration_s": self.duration_s - mark.duration_s,
                "depleted": self.depletions > mark.depletions}

    def as_dict(self) -> dict[str, float]:
        return {"wellbeing_mean": self.wellbeing_mean, "secure_fraction": self.secure_fraction,
                "depletions": float(self.depletions), "decisions": float(self.decisions),
                "duration_s": self.duration_s}


# -- seeds ------------------------------------------------------------------------------------
def seeds_for(seed: int) -> tuple[np.random.SeedSequence, np.random.Generator]:
    """Independent streams for the world and the agent from one run seed."""
    world_seq, agent_seq = np.random.SeedSequence(seed).spawn(2)
    return world_seq, np.random.default_rng(agent_seq)


def policy_seed(seed: int) -> np.random.SeedSequence:
    """A third stream, the policy's own (a planner's samples), independent of the other two."""
    return np.random.SeedSequence(seed).spawn(3)[2]
