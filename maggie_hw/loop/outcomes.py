"""How a skill run ends, and which endings the robot learns from.

The names follow ROS 2 actions (DESIGN §3). A run that *ran* — succeeded, or failed by its
own error, a deadline or a lost board — is learned from: the robot learns from failures
through the change of wellbeing. One that was rejected (infeasible) or canceled (operator,
e-stop) never ran to an outcome of its own and is not.
"""

from __future__ import annotations

SUCCEEDED = "succeeded"
FAILED = "failed"
CANCELED = "canceled"
REJECTED = "rejected"

OUTCOMES = (SUCCEEDED, FAILED, CANCELED, REJECTED)
LEARNED_FROM = frozenset({SUCCEEDED, FAILED})
