"""The lab's wiring: how the robot's boards meet the scenario's objects, states and actions.

The scenario says *what* the world is (a player that is far or near, music, a dock, a
battery level); the boards say what they sense and do (a base that goes to a target and
reports where it is, a battery board, an IR board that hears the room). This module is the
one place that ties the two together for Maggie's lab: which reading means which state,
and which skill — which board command — each action is. The robot's perception and skills
and the emulated boards are all handed the same :class:`Wiring`, bound to a scenario;
nothing else in the package names the lab's objects.

A scenario whose objects are not these (the glass world, say) runs in the fast simulator;
on the robot it needs a wiring of its own, and binding says what is missing.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from maggie_hw.errors import ConfigError
from maggie_hw.scenario.model import Scenario


# -- the kinds of skill the boards can carry out -------------------------------------------
@dataclass(frozen=True)
class GoTo:
    """Base ``go_to(target)`` until it reports ``arrived`` and ``location``."""

    target: str                   # BASE_Command.Target
    location: str                 # BASE_Status.Location once there


@dataclass(frozen=True)
class Charge:
    """Base ``go_to(target)``, charger contact, then stay until the action's level target."""

    target: str


@dataclass(frozen=True)
class Dance:
    """Base ``dance(duration)``; succeeds only if the music still plays at its end."""


@dataclass(frozen=True)
class IrCode:
    """IR ``send(code)``, acknowledged, then the music heard to be ``music_after`` by the end
    of the action's duration; a code the player missed shows ``patience_s`` after that."""

    code: str
    music_after: bool
    patience_s: float = 10.0


@dataclass(frozen=True)
class Wait:
    """No board: last the action's duration, then succeed (idle, remain)."""


SkillKind = GoTo | Charge | Dance | IrCode | Wait


@dataclass(frozen=True)
class Wiring:
    """Names on both sides; :meth:`bind` resolves them against a scenario."""

    player: str                   # the object the base goes to
    player_far: str
    player_near_quiet: str        # near it, no music heard
    player_near_playing: str      # near it, music heard
    near_player: str              # BASE_Status.Location that means near the player
    music: str
    music_on: str
    music_off: str
    dock: str
    plugged: str                  # charger contact
    unplugged: str
    battery: str                  # the level the battery board reports
    sound_threshold_db: float     # music is heard above this level
    skills: Mapping[str, SkillKind] = field(default_factory=dict)

    def bind(self, scenario: Scenario) -> BoundWiring:
        """Indices into ``scenario``; a ConfigError naming what the scenario lacks."""
        def obj(name: str) -> int:
            try:
                return scenario.object_index(name)
            except KeyError:
                raise ConfigError(f"scenario {scenario.name!r} has no object {name!r}, which the "
                                  "robot's wiring needs") from None

        def state(o: int, name: str) -> int:
            states = scenario.objects[o].states
            if name not in states:
                raise ConfigError(f"scenario {scenario.name!r}: object {scenario.objects[o].name!r} "
                                  f"has no state {name!r}, which the robot's wiring needs")
            return states.index(name)

        player, music, dock = obj(self.player), obj(self.music), obj(self.dock)
        self._check_promised(scenario, player, music, state)
        levels = [lv.name for lv in scenario.levels]
        if self.battery not in levels:
            raise ConfigError(f"scenario {scenario.name!r} has no level {self.battery!r}, which the "
                              "robot's wiring needs")
        missing = [a.name for a in scenario.actions if a.name not in self.skills]
        if missing:
            raise ConfigError("the robot has no skill for action(s) " + ", ".join(missing)
                              + " (skills: " + ", ".join(sorted(self.skills)) + ")")
        return BoundWiring(
            scenario=scenario, wiring=self,
            player=player, player_far=state(player, self.player_far),
            player_near_quiet=state(player, self.player_near_quiet),
            player_near_playing=state(player, self.player_near_playing),
            music=music, music_on=state(music, self.music_on), music_off=state(music, self.music_off),
            dock=dock, plugged=state(dock, self.plugged), unplugged=state(dock, self.unplugged),
            battery=levels.index(self.battery),
            skills={a.index: self.skills[a.name] for a in scenario.actions})


    def _check_promised(self, scenario: Scenario, player: int, music: int, state: Any) -> None:
        """The robot tells the player on from off near it by the music it hears: the
        scenario must promise that (``seen_with``), so that its loader checks the world never
        reaches a state the robot would take for the other."""
        quiet, playing = state(player, self.player_near_quiet), state(player, self.player_near_playing)
        off, on = state(music, self.music_off), state(music, self.music_on)
        promised = {st: c.terms for st, c in scenario.objects[player].seen_with}
        if promised.get(quiet) != ((music, frozenset({off})),) or \
                promised.get(playing) != ((music, frozenset({on})),):
            wanted = (f'{self.player_near_quiet} = {{ {self.music} = "{self.music_off}" }}, '
                      f'{self.player_near_playing} = {{ {self.music} = "{self.music_on}" }}')
            raise ConfigError(
                f"scenario {scenario.name!r}: the robot tells {self.player} {self.player_near_playing!r} "
                f"from {self.player_near_quiet!r} by the music it hears, and the scenario must say "
                f"so: [objects.{self.player}] seen_with = {{ {wanted} }}")


@dataclass(frozen=True)
class BoundWiring:
    """A wiring resolved against one scenario: object, state, level and action indices."""

    scenario: Scenario
    wiring: Wiring
    player: int
    player_far: int
    player_near_quiet: int
    player_near_playing: int
    music: int
    music_on: int
    music_off: int
    dock: int
    plugged: int
    unplugged: int
    battery: int
    skills: Mapping[int, SkillKind]

    def base_targets(self) -> dict[str, int]:
        """The base's go-to targets and the action each one carries out."""
        return {k.target: a for a, k in self.skills.items() if isinstance(k, (GoTo, Charge))}

    def dance_action(self) -> int | None:
        return next((a for a, k in self.skills.items() if isinstance(k, Dance)), None)

    def ir_codes(self) -> dict[str, int]:
        """The IR codes and the action each one starts."""
        return {k.code: a for a, k in self.skills.items() if isinstance(k, IrCode)}


LAB_WIRING = Wiring(
    player="player", player_far="far", player_near_quiet="near_off", player_near_playing="near_on",
    near_player="near_player", music="music", music_on="listening", music_off="not_listening",
    dock="dock", plugged="plugged", unplugged="unplugged",
    battery="battery", sound_threshold_db=50.0,
    skills={
        "go_to_player": GoTo("player", location="near_player"),
        "play": IrCode("play", music_after=True),
        "stop": IrCode("stop", music_after=False),
        "idle": Wait(),
        "dance": Dance(),
        "charge": Charge("dock"),
        "remain": Wait(),
    })
