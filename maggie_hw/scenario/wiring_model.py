"""A scenario's wiring as data: what the robot's boards report in each state, and which
board skill carries out each action.

The boards sense three things: where the base is (one of the wiring's numbered places, or
elsewhere: 0), whether the room's sound is above a threshold (music heard), and the charger's
contact. Each state of each object is told by a :class:`Seen` over those readings; each
action is one :data:`SkillKind`. The loader (``wiring_section``) checks the whole of it —
every state told apart from its object's others, every reading two objects share promised by
the scenario's ``seen_with`` — so the robot's perception and the emulated boards can trust it.
"""

from __future__ import annotations

from dataclasses import dataclass

# The numbers BASE_Command.Target, BASE_Status.Location and IR_Send.Code carry (the DBC's
# ranges, checked against it by the tests): 0 is "none" / "elsewhere", never a place.
PLACE_NUMBERS = (1, 255)
CODE_NUMBERS = (1, 255)
ELSEWHERE = 0


@dataclass(frozen=True)
class Readings:
    """What the boards report at one moment."""

    location: int                 # the place the base is at (ELSEWHERE: none of them)
    heard: bool                   # the room's sound above the threshold
    contact: bool                 # the charger's contact


@dataclass(frozen=True)
class Seen:
    """The readings one state shows; None: any value."""

    at: int | None = None         # the base reports this place ...
    away_from: int | None = None  # ... or any but this one
    sound: bool | None = None     # heard (True) or quiet (False)
    contact: bool | None = None

    def holds(self, r: Readings) -> bool:
        return ((self.at is None or r.location == self.at)
                and (self.away_from is None or r.location != self.away_from)
                and (self.sound is None or r.heard == self.sound)
                and (self.contact is None or r.contact == self.contact))

    def clash(self, other: Seen) -> str | None:
        """What makes ``self`` and ``other`` never shown together (the reading's name), or
        None when some readings show both."""
        if self.sound is not None and other.sound is not None and self.sound != other.sound:
            return "sound"
        if self.contact is not None and other.contact is not None and self.contact != other.contact:
            return "contact"
        if self.at is not None and (other.at not in (None, self.at) or other.away_from == self.at):
            return "place"
        if other.at is not None and self.away_from == other.at:
            return "place"
        return None


@dataclass(frozen=True)
class GoTo:
    """Base ``go_to(place)``; it succeeds when the base reports ``arrived`` at the place."""

    place: int


@dataclass(frozen=True)
class Charge:
    """Base ``go_to(place)``, the charger's contact, then stay until the action's level target."""

    place: int


@dataclass(frozen=True)
class Dance:
    """Base ``dance(duration)``; it succeeds only if the music is still heard at its end."""


@dataclass(frozen=True)
class IrCode:
    """IR ``send(code)``, acknowledged, then the sound heard to be ``heard_after`` by the end
    of the action's duration; a code the player missed shows ``patience_s`` after that."""

    code: int
    heard_after: bool
    patience_s: float = 10.0


@dataclass(frozen=True)
class Wait:
    """No board: last the action's duration, then succeed."""


SkillKind = GoTo | Charge | Dance | IrCode | Wait


@dataclass(frozen=True)
class WiringSpec:
    """The ``[wiring]`` section, resolved: names to numbers, indices into the scenario."""

    places: tuple[tuple[str, int], ...]         # (name, the number on the wire)
    codes: tuple[tuple[str, int], ...]
    sound_threshold_db: float
    battery: int | None                         # the level the battery board reports
    skills: tuple[SkillKind, ...]               # by action index
    seen: tuple[tuple[Seen, ...], ...]          # by object, by state
    gaps: tuple[str, ...] = ()                  # what it leaves unsaid (one line each): it
                                                # simulates, and the robot refuses it

    def place_name(self, number: int) -> str:
        return next((n for n, k in self.places if k == number), "elsewhere")

    def code_name(self, number: int) -> str:
        return next((n for n, k in self.codes if k == number), str(number))
