"""The robot's wiring: a scenario's ``[wiring]`` read both ways the boards need it.

The scenario says *what* the world is; its ``[wiring]`` section says how the robot's boards
carry it (``scenario.wiring_model``): numbered places the base goes to and reports, IR codes,
the skill of each action, the readings that show each state. This module binds that to one
scenario for the two sides of the bus — the robot's perception reads the boards' reports as
object states (:meth:`Wiring.seen`), the emulated boards render a world's states as the
reports a real room would give (:meth:`Wiring.readings`) — and refuses, before anything
runs, a world that has no wiring, naming what it lacks. Nothing here names any world's
objects: a scenario brings its own.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import fields

from maggie_hw.errors import ConfigError
from maggie_hw.scenario.model import Scenario
from maggie_hw.scenario.wiring_model import (
    ELSEWHERE,
    Charge,
    Dance,
    GoTo,
    IrCode,
    Readings,
    Seen,
    SkillKind,
    Wait,
    WiringSpec,
)

__all__ = ["ELSEWHERE", "Charge", "Dance", "GoTo", "IrCode", "Readings", "SkillKind", "Wait", "Wiring",
           "check_boards", "wiring_of"]


def wiring_of(scenario: Scenario) -> WiringSpec:
    """``scenario``'s wiring, or a ConfigError saying which keys the robot needs."""
    if scenario.wiring is None:
        raise ConfigError(
            f"scenario {scenario.name!r} ({scenario.source}) has no [wiring] section, which the robot "
            "needs to run it on its boards: wiring.places, wiring.actions (a skill for "
            + ", ".join(a.name for a in scenario.actions) + "), wiring.objects (the readings that "
            "show each state of " + ", ".join(o.name for o in scenario.objects)
            + "); docs/scenarios.md shows one. It still simulates (maggie simulate)")
    gaps = scenario.wiring.gaps
    if gaps:
        more = f" (and {len(gaps) - 1} more)" if len(gaps) > 1 else ""
        raise ConfigError(f"{gaps[0]}{more}: the robot cannot run scenario {scenario.name!r} on its "
                          "boards until its [wiring] says it (it still simulates)")
    return scenario.wiring


def check_boards(world: Scenario, told: Scenario) -> None:
    """The boards of ``world`` carry what the robot, told ``told``, asks of them: both wired,
    and alike (a place or a code numbered otherwise would be another skill on the boards)."""
    ours, theirs = wiring_of(told), wiring_of(world)
    if ours != theirs:
        differ = [f.name for f in fields(ours) if getattr(ours, f.name) != getattr(theirs, f.name)]
        raise ConfigError(f"scenario {world.name!r}'s boards are wired otherwise than the robot's "
                          f"{told.name!r} (their [wiring] differs in {', '.join(differ)}): the robot "
                          "would send its commands to other places and codes")


class Wiring:
    """One scenario's wiring, bound: skills by action index, and the readings each way."""

    def __init__(self, scenario: Scenario) -> None:
        self.scenario = scenario
        self.spec = spec = wiring_of(scenario)
        self.skills: dict[int, SkillKind] = dict(enumerate(spec.skills))
        self.sound_threshold_db = spec.sound_threshold_db
        self.battery = spec.battery
        # the first charge's place: where a charger contact the robot starts on is
        self._charge_places = [k.place for k in spec.skills if isinstance(k, Charge)]
        # The objects whose every state says the sound (the music) or the contact (the dock)
        # make that reading: in the middle of an action the world's objects may disagree for
        # a while (the music stopped, the player not yet off), the boards hear the source.
        self._sound_from = self._sources(lambda v: v.sound)
        self._contact_from = self._sources(lambda v: v.contact)

    def _sources(self, reading: Callable[[Seen], bool | None]) -> list[int]:
        every = [o for o, states in enumerate(self.spec.seen) if all(reading(v) is not None for v in states)]
        return every or [o for o, states in enumerate(self.spec.seen) if any(reading(v) for v in states)]

    # -- the robot's side: reports -> states ----------------------------------------------
    def seen(self, r: Readings) -> list[tuple[int, int]]:
        """(object, state) for every object one of whose states ``r`` shows (none shows an
        object's state in readings its wiring leaves out: it stays where it was seen)."""
        out = []
        for obj, states in enumerate(self.spec.seen):
            state = next((s for s, seen in enumerate(states) if seen.holds(r)), None)
            if state is not None:
                out.append((obj, state))
        return out

    def contact_in(self, states: Sequence[int]) -> bool:
        """Whether the charger's contact is made in the world ``states``."""
        return any(self.spec.seen[o][states[o]].contact is True for o in self._contact_from)

    # -- the boards' side: states -> reports ----------------------------------------------
    def readings(self, states: Sequence[int], charged_at: int | None = None) -> Readings:
        """What the boards report of a world in ``states``: the place a state is seen at, else
        the charger's place when its contact is made (``charged_at``: the last charge's
        place), else elsewhere; the sound and the contact as their sources' states say."""
        seen = self.spec.seen
        contact = self.contact_in(states)
        location = next((v.at for v in (seen[o][s] for o, s in enumerate(states)) if v.at is not None),
                        None)
        if location is None:
            charger = charged_at if charged_at is not None else next(iter(self._charge_places), None)
            location = charger if contact and charger is not None else ELSEWHERE
        heard = any(seen[o][states[o]].sound is True for o in self._sound_from)
        return Readings(location=location, heard=heard, contact=contact)

    def base_targets(self) -> dict[int, int]:
        """The base's go-to places (numbers) and the action each one carries out."""
        return {k.place: a for a, k in self.skills.items() if isinstance(k, GoTo | Charge)}

    def charges(self) -> set[int]:
        return {a for a, k in self.skills.items() if isinstance(k, Charge)}

    def dance_action(self) -> int | None:
        return next((a for a, k in self.skills.items() if isinstance(k, Dance)), None)

    def ir_codes(self) -> dict[int, int]:
        """The IR codes (numbers) and the action each one starts."""
        return {k.code: a for a, k in self.skills.items() if isinstance(k, IrCode)}

    def place_name(self, number: int) -> str:
        return self.spec.place_name(number)
