"""One ``transitions`` machine per scenario object: the robot's state relative to it.

The machines are built from the scenario (its objects and states), never from code that
knows the lab. They move only on perception (``perceive_<state>`` triggers, fired by the
robot's perception from driver events), so a collateral change is something the robot
*observed* on the bus, never something assumed from the action it ran. One thread — the
control loop — owns them.
"""

from __future__ import annotations

from collections.abc import Callable
from enum import Enum
from typing import Any

from transitions import Machine, State

from maggie_hw.scenario.model import Scenario, StateVector


class ObjectState:
    """The model a machine drives; ``state`` is set by the machine."""

    state: str
    trigger: Callable[..., bool]       # bound by transitions: fire a trigger by its name

    def __init__(self, name: str) -> None:
        self.name = name


def perceive_trigger(state: str) -> str:
    return f"perceive_{state}"


class ObjectMachines:
    def __init__(self, scenario: Scenario, machine_cls: type[Machine] = Machine,
                 **machine_kwargs: Any) -> None:
        """``machine_cls`` / ``machine_kwargs``: e.g. GraphMachine to draw the same machines."""
        self.scenario = scenario
        self.models: list[ObjectState] = []
        self.machines: list[Machine] = []
        for obj in scenario.objects:
            model = ObjectState(obj.name)
            machine = machine_cls(model=model, states=list(obj.states), initial=obj.states[obj.initial],
                                  auto_transitions=False, ignore_invalid_triggers=False, **machine_kwargs)
            for target in obj.states:
                others: list[str | Enum | State] = [s for s in obj.states if s != target]
                if others:
                    machine.add_transition(perceive_trigger(target), others, target)
            self.models.append(model)
            self.machines.append(machine)
        self.changes = 0

    def perceive(self, obj: int, state: str) -> bool:
        """Move object ``obj`` to ``state`` if it is elsewhere; True when it moved."""
        model = self.models[obj]
        if model.state == state:
            return False
        model.trigger(perceive_trigger(state))
        self.changes += 1
        return True

    def perceive_index(self, obj: int, state: int) -> bool:
        """``perceive`` by state index."""
        return self.perceive(obj, self.scenario.objects[obj].states[state])

    def state_vector(self) -> StateVector:
        return tuple(o.states.index(m.state) for o, m in zip(self.scenario.objects, self.models))

    def state_names(self) -> dict[str, str]:
        return {m.name: m.state for m in self.models}
