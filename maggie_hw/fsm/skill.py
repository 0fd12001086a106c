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

from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from transitions import EventData, Machine

from maggie_hw.vocabulary import CANCELED, FAILED, OUTCOMES, REJECTED, SUCCEEDED

PENDING, RUNNING = "pending", "running"
STATES = [PENDING, RUNNING, *OUTCOMES]
FINAL = frozenset(OUTCOMES)

if TYPE_CHECKING:
    from transitions.core import TransitionConfigDict

TRANSITIONS: list[TransitionConfigDict] = [
    {"trigger": "launch", "source": PENDING, "dest": RUNNING},
    {"trigger": "refuse", "source": PENDING, "dest": REJECTED},
    {"trigger": "reach_goal", "source": RUNNING, "dest": SUCCEEDED},
    {"trigger": "fail", "source": RUNNING, "dest": FAILED},
    {"trigger": "cancel", "source": [PENDING, RUNNING], "dest": CANCELED},
]


class SkillRun:
    """One run of one skill. The plain machine is built once and shared: each run is
    added to it as a model (transitions keeps one state per model), which costs a fraction
    of building a machine per run. ``machine_cls`` builds a machine of its own instead
    (e.g. GraphMachine, to draw it)."""

    state: str
    _shared: Machine | None = None
    # the triggers transitions binds to each model (annotations only: no attribute is made,
    # so transitions still binds them; each returns True once the transition has happened)
    launch: Callable[..., bool]
    refuse: Callable[..., bool]
    reach_goal: Callable[..., bool]
    fail: Callable[..., bool]
    cancel: Callable[..., bool]

    def __init__(self, action: str, on_success: Callable[[], None] | None = None,
                 machine_cls: type[Machine] | None = None, **machine_kwargs: object) -> None:
        self.action = action
        self.reason = ""
        self._on_success = on_success
        self.effects_applied = 0
        if machine_cls is None:
            if SkillRun._shared is None:
                SkillRun._shared = _build(Machine, None)
            self.machine = SkillRun._shared
            self.machine.add_model(self)
        else:
            self.machine = _build(machine_cls, self, **machine_kwargs)

    def _keep_reason(self, event: EventData) -> None:
        self.reason = event.kwargs.get("reason", self.reason)

    def _apply_effects(self, event: EventData) -> None:
        self.effects_applied += 1
        if self._on_success is not None:
            self._on_success()

    def _finished(self, event: EventData) -> None:
        if self.done and self.machine is SkillRun._shared:
            self.machine.remove_model(self)      # the run keeps its final state

    @property
    def done(self) -> bool:
        return self.state in FINAL


def _build(machine_cls: type[Machine], model: Any, **kwargs: Any) -> Machine:
    machine = machine_cls(model=model, states=STATES, transitions=TRANSITIONS, initial=PENDING,
                          auto_transitions=False, send_event=True,
                          after_state_change=["_keep_reason", "_finished"], **kwargs)
    machine.on_enter_succeeded("_apply_effects")
    return machine
