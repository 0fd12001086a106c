"""One ``transitions`` machine per scenario object: the robot's state relative to it.

The machines are declared from the scenario's own changes of the world — each action's
outcomes, its collateral changes, a level's depletion, the spontaneous events, in the
scenario as written and in each of its drifts — never from code that knows the lab. A move
no change leads to raises ``ImpossibleTransition``: the machines are what the scenario claims
the world can do, checked against what the robot perceives. They move only on perception
(``perceive_<state>`` triggers, fired by the robot's perception from driver events), so a
collateral change is something the robot *observed* on the bus, never something assumed from
the action it ran; ``sync`` puts a machine where the sensors say without a transition (the
robot's perception does, and counts it, when the world did what the scenario did not say).
One thread — the control loop — owns them.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from enum import Enum
from typing import Any

from transitions import Machine, MachineError, State

from maggie_hw.errors import ImpossibleTransition
from maggie_hw.scenario.model import Scenario, StateVector, Transition

Move = tuple[int, int]          # (from state, to state) of one object


class ObjectState:
    """The model a machine drives; ``state`` is set by the machine."""

    state: str
    trigger: Callable[..., bool]       # bound by transitions: fire a trigger by its name

    def __init__(self, name: str) -> None:
        self.name = name


def perceive_trigger(state: str) -> str:
    return f"perceive_{state}"


def _add(scenario: Scenario, moves: list[set[Move]], changes: Iterable[Transition]) -> None:
    for t in changes:
        n = len(scenario.objects[t.obj].states)
        moves[t.obj].update((s, t.to) for s in (t.from_states or range(n)) if s != t.to)


def moves_during(scenario: Scenario) -> dict[int | None, list[set[Move]]]:
    """Per action (None: no skill running), per object, every (from, to) a change of the world
    can make while it runs: the action's own outcome (from the states it runs in) and its
    collateral changes, and what happens by itself — a depletion, an event — in the scenario
    and in each world it drifts to. A move outside them is the world doing what the scenario
    says it cannot."""
    spontaneous: list[set[Move]] = [set() for _ in scenario.objects]
    own: dict[int | None, list[set[Move]]] = {None: [set() for _ in scenario.objects]}
    for world in (scenario, *(d.numbers for d in scenario.drift)):
        for a in world.actions:
            moves = own.setdefault(a.index, [set() for _ in scenario.objects])
            moves[a.obj].update((s, o.state) for o in a.outcomes for s in a.from_states if s != o.state)
            _add(scenario, moves, a.collateral)
        for lv in world.levels:
            if lv.depletion is not None:
                _add(scenario, spontaneous, lv.depletion.transitions)
        for ev in world.events:
            _add(scenario, spontaneous, ev.transitions)
    return {a: [m | s for m, s in zip(moves, spontaneous)] for a, moves in own.items()}


def world_moves(scenario: Scenario) -> list[set[Move]]:
    """Per object, every (from, to) some change of the world makes: an action's outcome (from
    the states it runs in), a collateral change, a depletion, an event — of the scenario and of
    each world it drifts to."""
    moves: list[set[Move]] = [set() for _ in scenario.objects]
    for during in moves_during(scenario).values():
        for obj, m in enumerate(during):
            moves[obj] |= m
    return moves


class ObjectMachines:
    def __init__(self, scenario: Scenario, machine_cls: type[Machine] = Machine,
                 **machine_kwargs: Any) -> None:
        """``machine_cls`` / ``machine_kwargs``: e.g. GraphMachine to draw the same machines."""
        self.scenario = scenario
        self.models: list[ObjectState] = []
        self.machines: list[Machine] = []
        for obj, moves in zip(scenario.objects, world_moves(scenario)):
            model = ObjectState(obj.name)
            machine = machine_cls(model=model, states=list(obj.states), initial=obj.states[obj.initial],
                                  auto_transitions=False, ignore_invalid_triggers=False, **machine_kwargs)
            for to, target in enumerate(obj.states):
                sources: list[str | Enum | State] = [obj.states[s] for s in range(len(obj.states))
                                                     if (s, to) in moves]
                if sources:
                    machine.add_transition(perceive_trigger(target), sources, target)
            self.models.append(model)
            self.machines.append(machine)
        self.changes = 0

    def perceive(self, obj: int, state: str) -> bool:
        """Move object ``obj`` to ``state`` if it is elsewhere; True when it moved. Raises
        ImpossibleTransition where no change of the world leads there from where it is."""
        model = self.models[obj]
        if model.state == state:
            return False
        try:
            model.trigger(perceive_trigger(state))
        except (MachineError, AttributeError):      # no such transition, from here or at all
            raise ImpossibleTransition(
                f"{model.name}: {model.state} -> {state} is no change of the world in scenario "
                f"{self.scenario.name}") from None
        self.changes += 1
        return True

    def perceive_index(self, obj: int, state: int) -> bool:
        """``perceive`` by state index."""
        return self.perceive(obj, self.scenario.objects[obj].states[state])

    def sync_index(self, obj: int, state: int) -> None:
        """Object ``obj`` in ``state`` without a transition: where the sensors say it is."""
        self.machines[obj].set_state(self.scenario.objects[obj].states[state], model=self.models[obj])
        self.changes += 1

    def state_vector(self) -> StateVector:
        return tuple(o.states.index(m.state) for o, m in zip(self.scenario.objects, self.models))

    def state_names(self) -> dict[str, str]:
        return {m.name: m.state for m in self.models}
