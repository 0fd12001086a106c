"""Perception of the lab: driver events -> object states (moving the object machines).

player: near_on / near_off when the base is near the player (on if music is heard), else far;
music: listening when the sound level is above the threshold; dock: plugged on charger
contact. A depletion is seen when the battery reaches its minimum while the robot was not
plugged. Everything here is observed on the bus; nothing is assumed from the action run.
"""

from __future__ import annotations

from maggie_hw.drivers.events import BaseStatus, BatteryStatus, Event, SoundLevel
from maggie_hw.fsm.objects import ObjectMachines
from maggie_hw.scenario.model import Scenario

SOUND_THRESHOLD_DB = 50.0


class LabPerception:
    def __init__(self, scenario: Scenario, machines: ObjectMachines,
                 sound_threshold_db: float = SOUND_THRESHOLD_DB) -> None:
        self.scenario = scenario
        self.machines = machines
        self.threshold = sound_threshold_db
        self.location = "elsewhere"
        self.playing = False
        self.plugged = True
        self.battery = scenario.levels[0].initial
        self._player = scenario.object_index("player")
        self._music = scenario.object_index("music")
        self._dock = scenario.object_index("dock")
        level = scenario.levels[0]
        self._minimum = level.minimum
        self._depletion = level.depletion
        self.depleted = False           # set when seen; the loop clears it

    def levels(self) -> list[float]:
        return [self.battery]

    def on_event(self, ev: Event) -> None:
        if isinstance(ev, BaseStatus):
            self.location = ev.location
        elif isinstance(ev, SoundLevel):
            self.playing = ev.db > self.threshold
        elif isinstance(ev, BatteryStatus):
            was_low = self.battery <= self._minimum + 1e-9
            self.battery = ev.level
            if (self._depletion is not None and ev.level <= self._minimum + 1e-9 and not was_low
                    and not self._depletion.unless.holds(self.machines.state_vector())):
                self.depleted = True
            self.plugged = ev.plugged
        else:
            return
        self._update()

    def _update(self) -> None:
        m = self.machines
        if self.location == "near_player":
            m.perceive(self._player, "near_on" if self.playing else "near_off")
        else:
            m.perceive(self._player, "far")
        m.perceive(self._music, "listening" if self.playing else "not_listening")
        m.perceive(self._dock, "plugged" if self.plugged else "unplugged")
