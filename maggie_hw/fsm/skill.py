"""The lifecycle of one skill run, as a ``transitions`` machine (ROS 2 action names).

    pending --launch--> running --reach_goal--> succeeded   (drive effects applied, once)
    pending --refuse--> rejected                           (action infeasible: no effects)
    running --fail(reason)--> failed                       (own error, deadline, board lost)
    running --cancel(reason)--> canceled                   (e-stop, operator, override)

Trigger names are kept apart from the lab's action names (the lab has an action "stop").
Drive effects are a callback on entering ``succeeded`` only, so a failed or canceled run
can never apply them.
"""

from __future__ import annotations

from typing import Any, Callable

from transitions import EventData, Machine

PENDING, RUNNING, SUCCEEDED, FAILED, CANCELED, REJECTED = (
    "pending", "running", "succeeded", "failed", "canceled", "rejected")
STATES = [PENDING, RUNNING, SUCCEEDED, FAILED, CANCELED, REJECTED]
FINAL = {SUCCEEDED, FAILED, CANCELED, REJECTED}

TRANSITIONS = [
    {"trigger": "launch", "source": PENDING, "dest": RUNNING},
    {"trigger": "refuse", "source": PENDING, "dest": REJECTED},
    {"trigger": "reach_goal", "source": RUNNING, "dest": SUCCEEDED},
    {"trigger": "fail", "source": RUNNING, "dest": FAILED},
    {"trigger": "cancel", "source": [PENDING, RUNNING], "dest": CANCELED},
]


class SkillRun:
    state: str

    def __init__(self, action: str, on_success: Callable[[], None] | None = None,
                 machine_cls: type[Machine] = Machine, **machine_kwargs: Any) -> None:
        self.action = action
        self.reason = ""
        self._on_success = on_success
        self.effects_applied = 0
        self.machine = machine_cls(model=self, states=STATES, transitions=TRANSITIONS,
                                   initial=PENDING, auto_transitions=False, send_event=True,
                                   after_state_change="_keep_reason", **machine_kwargs)
        self.machine.on_enter_succeeded("_apply_effects")

    def _keep_reason(self, event: EventData) -> None:
        self.reason = event.kwargs.get("reason", self.reason)

    def _apply_effects(self, event: EventData) -> None:
        self.effects_applied += 1
        if self._on_success is not None:
            self._on_success()

    @property
    def done(self) -> bool:
        return self.state in FINAL
