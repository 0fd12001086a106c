"""What the world did that the robot's scenario says it cannot: the robot's surprises.

The object machines move on what the boards report; the scenario says which moves each
change of the world makes — an action's outcome and collateral changes while it runs,
events and depletions at any time (``fsm.objects.moves_during``). A move outside what the
running skill (or, between two skills, the one before, whose effects may be seen late) and
the spontaneous changes can make is the world saying the scenario is wrong: counted here by
object, from, to and during what (an action's name, or ``idle``), the first robot time each
kind was seen kept, and each new kind handed once to whoever says it (the service, on
stderr). The robot acts on what it perceives all the same: perception puts the machine where
the boards say.

A move the scenario does explain, by an event, may still be one: an event seen under one skill
far more often than its law allows there (``robot.event_excess``) is listed beside them.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from maggie_hw.fsm.objects import moves_during
from maggie_hw.robot.event_excess import IDLE, EventExcess, Move, said
from maggie_hw.scenario.model import Scenario, StateVector


@dataclass(frozen=True)
class Surprise:
    object: str
    from_state: str
    to_state: str
    during: str                 # the action running, or IDLE

    def __str__(self) -> str:
        return f"{self.object} {self.from_state} -> {self.to_state} " + (
            "with no skill running" if self.during == IDLE else f"during {self.during}")


@dataclass(frozen=True)
class Excess:
    """An event seen under one skill far more often than its law allows, as it is said."""

    said: dict[str, Any]

    def __str__(self) -> str:
        return said(self.said)


class Surprises:
    """The moves the scenario says cannot happen, counted by kind, and the events seen far
    more often than their law allows (``excess``); each new one handed once to ``take_new``."""

    def __init__(self, scenario: Scenario) -> None:
        self.scenario = scenario
        self.allowed = moves_during(scenario)
        self.counts: dict[Surprise, int] = {}
        self.first_s: dict[Surprise, float] = {}
        self.new: list[Surprise | Excess] = []  # kinds seen but not yet said
        self.excess = EventExcess(scenario)
        self._excess_said: set[tuple[str, str, str, str]] = set()

    def check(self, before: StateVector, after: StateVector, action: int | None,
              last_action: int | None, robot_s: float) -> list[Surprise]:
        """The moves from ``before`` to ``after`` (seen at ``robot_s``) that no change of the
        world makes while ``action`` runs (None: no skill; then ``last_action``'s late
        effects are no surprise), counted; returns them."""
        allowed = self.allowed[action] if action is not None else [
            a | b for a, b in zip(self.allowed[None], self.allowed.get(last_action, self.allowed[None]))]
        out = []
        for obj, (a, b) in enumerate(zip(before, after)):
            if a == b or (a, b) in allowed[obj]:
                continue
            o = self.scenario.objects[obj]
            s = Surprise(o.name, o.states[a], o.states[b],
                         IDLE if action is None else self.scenario.actions[action].name)
            if s not in self.counts:
                self.counts[s] = 0
                self.first_s[s] = robot_s
                self.new.append(s)
            self.counts[s] += 1
            out.append(s)
        return out

    def lived(self, start_states: StateVector, action: int | None, start_s: float, end_s: float,
              moves: list[Move] | tuple[Move, ...], end_states: StateVector) -> None:
        """A step's stretch of robot time, for the events' statistics (``EventExcess.lived``)."""
        self.excess.lived(start_states, action, start_s, end_s, moves, end_states)
        for u in self.excess.unexpected():
            kind = (u["object"], u["from"], u["to"], u["during"])
            if kind not in self._excess_said:
                self._excess_said.add(kind)
                self.new.append(Excess(u))

    def take_new(self) -> list[Surprise | Excess]:
        new, self.new = self.new, []
        return new

    def report(self) -> list[dict[str, Any]]:
        """Every kind seen, with its count and when it was first seen, then the events seen
        far more often than their law allows (JSON-ready)."""
        return [{"object": s.object, "from": s.from_state, "to": s.to_state, "during": s.during,
                 "count": n, "first_s": self.first_s[s]} for s, n in self.counts.items()] \
            + self.excess.unexpected()
