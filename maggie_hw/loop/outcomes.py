"""How a skill run ends, and which endings the robot learns from.

The names follow ROS 2 actions (DESIGN §3). A run that *ran* — succeeded, or failed by its
own error or a deadline — is learned from: the robot learns from failures through the change
of wellbeing. One that was rejected (infeasible) or canceled (operator, e-stop) never ran to
an outcome of its own and is not; nor is one that failed because the robot's own
infrastructure failed (a board lost or restarted, a command not acknowledged or refused by
a board, the bus down): that is no experience of the world (DESIGN §6). The environment
says so with ``info["infrastructure"]``.
"""

from __future__ import annotations

from typing import Any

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
