"""Perception: driver events -> object states, through the wiring (moving the object machines).

The boards report three readings — the place the base is at, the room's sound (heard above
the wiring's threshold), the charger's contact — and the scenario's ``[wiring]`` says which
readings show each state of each object (``Wiring.seen``). The battery board's level is the
wiring's battery level. A depletion is seen when the battery board's cut-off comes on — not
from the level, which a gauge reads with noise (a reading of 0.0 % may be an empty battery
or a noisy one). Everything here is observed on the bus; nothing is assumed from the action run.
"""

from __future__ import annotations

from maggie_hw.drivers.events import BaseStatus, BatteryStatus, Event, SoundLevel
from maggie_hw.errors import ImpossibleTransition
from maggie_hw.fsm.objects import ObjectMachines
from maggie_hw.wiring import ELSEWHERE, Readings, Wiring


class BoardPerception:
    def __init__(self, wiring: Wiring, machines: ObjectMachines) -> None:
        self.wiring = wiring
        self.scenario = wiring.scenario
        self.machines = machines
        self.threshold = wiring.sound_threshold_db
        self.location = ELSEWHERE             # the place the base reports, by its number
        self.playing = False                  # the room's sound heard
        self._levels = [lv.initial for lv in self.scenario.levels]
        self._battery = wiring.battery
        level = None if wiring.battery is None else self.scenario.levels[wiring.battery]
        self._depletion = None if level is None else level.depletion
        self.plugged = wiring.contact_in(machines.state_vector())
        self.cutoff = False

    @property
    def battery(self) -> float:
        """The level the battery board reports (100 where the world has none wired)."""
        return 100.0 if self._battery is None else self._levels[self._battery]

    def levels(self) -> list[float]:
        """Every level of the scenario in its order: the battery as last reported, any other
        at its initial value (no board reports it)."""
        return list(self._levels)

    def on_event(self, ev: Event) -> bool:
        """Move the object machines to what ``ev`` shows; True when it shows a depletion."""
        depleted = False
        if isinstance(ev, BaseStatus):
            self.location = ev.location
        elif isinstance(ev, SoundLevel):
            self.playing = ev.db > self.threshold
        elif isinstance(ev, BatteryStatus):
            if self._battery is not None:
                self._levels[self._battery] = ev.level
            depleted = self._depletion is not None and ev.cutoff and not self.cutoff
            self.cutoff = ev.cutoff
            self.plugged = ev.plugged
        else:
            return False
        self._update()
        return depleted

    def _update(self) -> None:
        for obj, state in self.wiring.seen(Readings(self.location, self.playing, self.plugged)):
            self._perceive(obj, state)

    def _perceive(self, obj: int, state: int) -> None:
        """The machine where the boards say: by its transition, or — a move no change of the
        scenario's world makes — put there (the robot's surprises count it)."""
        try:
            self.machines.perceive_index(obj, state)
        except ImpossibleTransition:
            self.machines.sync_index(obj, state)
