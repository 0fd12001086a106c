"""Perception: driver events -> object states, through the wiring (moving the object machines).

The player object is near (playing or quiet, by the music heard) when the base reports the
location near the player, else far; the music object is on when the sound level is above
the wiring's threshold; the dock object is plugged on charger contact. A depletion is seen
when the battery board's cut-off comes on — not from the level, which a gauge reads with
noise (a reading of 0.0 % may be an empty battery or a noisy one).
Everything here is observed on the bus; nothing is assumed from the action run.
"""

from __future__ import annotations

from maggie_hw.drivers.events import BaseStatus, BatteryStatus, Event, SoundLevel
from maggie_hw.errors import ImpossibleTransition
from maggie_hw.fsm.objects import ObjectMachines
from maggie_hw.wiring import BoundWiring


class BoardPerception:
    def __init__(self, wiring: BoundWiring, machines: ObjectMachines) -> None:
        self.wiring = wiring
        self.scenario = wiring.scenario
        self.machines = machines
        self.threshold = wiring.wiring.sound_threshold_db
        self.location = "elsewhere"
        self.playing = False
        self._levels = [lv.initial for lv in self.scenario.levels]
        self._battery = wiring.battery
        level = self.scenario.levels[wiring.battery]
        self._minimum = level.minimum
        self._depletion = level.depletion
        self.plugged = machines.state_vector()[wiring.dock] == wiring.plugged
        self.cutoff = False

    @property
    def battery(self) -> float:
        return self._levels[self._battery]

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
            self._levels[self._battery] = ev.level
            depleted = self._depletion is not None and ev.cutoff and not self.cutoff
            self.cutoff = ev.cutoff
            self.plugged = ev.plugged
        else:
            return False
        self._update()
        return depleted

    def _update(self) -> None:
        w = self.wiring
        if self.location == w.wiring.near_player:
            self._perceive(w.player, w.player_near_playing if self.playing else w.player_near_quiet)
        else:
            self._perceive(w.player, w.player_far)
        self._perceive(w.music, w.music_on if self.playing else w.music_off)
        self._perceive(w.dock, w.plugged if self.plugged else w.unplugged)

    def _perceive(self, obj: int, state: int) -> None:
        """The machine where the boards say: by its transition, or — a move no change of the
        scenario's world makes — put there (the robot's surprises count it)."""
        try:
            self.machines.perceive_index(obj, state)
        except ImpossibleTransition:
            self.machines.sync_index(obj, state)
