"""The ``[wiring]`` section of a scenario file: how the robot's boards carry its world.

Read and checked like the rest of the file, each mistake one line at its key: a place or a
code without a number the wire can carry or with another's number, a skill naming no place
or code, readings another state of its object shows too (the robot could not tell them
apart), readings two objects' states can never show together that the scenario does not
promise apart (``seen_with``: the world is then checked to keep that promise), a go-to whose
result is not seen at its place, a charge whose result is not seen on the contact.

What it leaves unsaid — an action with no skill, an object or a state with no readings (a
lab with a lamp added) — is kept as its gaps, each the same one line: the world simulates,
and the robot refuses it with that line before anything runs.
"""

from __future__ import annotations

from typing import Any

from maggie_hw.scenario.file_refs import FileRefs
from maggie_hw.scenario.model import ActionSpec, ObjectSpec
from maggie_hw.scenario.wiring_model import (
    CODE_NUMBERS,
    PLACE_NUMBERS,
    Charge,
    Dance,
    GoTo,
    IrCode,
    Seen,
    SkillKind,
    Wait,
    WiringSpec,
)
from maggie_hw.tomlfile import got, toml_value

SKILL_KEYS = ("go_to", "charge", "dance", "ir", "wait")
SOUNDS = {"heard": True, "quiet": False}
DEFAULT_THRESHOLD_DB = 50.0


def _said(seen: Seen, places: dict[int, str]) -> str:
    """A state's readings in the file's words."""
    parts = []
    if seen.at is not None:
        parts.append(f'at = "{places[seen.at]}"')
    if seen.away_from is not None:
        parts.append(f'away_from = "{places[seen.away_from]}"')
    if seen.sound is not None:
        parts.append(f'sound = "{"heard" if seen.sound else "quiet"}"')
    if seen.contact is not None:
        parts.append(f"contact = {'true' if seen.contact else 'false'}")
    return "{ " + ", ".join(parts) + " }" if parts else "{ } (any readings)"


class WiringSection(FileRefs):
    """Reads ``[wiring]`` once the objects, actions and levels are known."""

    def wiring(self, table: dict[str, Any], actions: list[ActionSpec],
               objects: list[ObjectSpec]) -> WiringSpec:
        self.only(table, "wiring", {"sound_threshold_db", "battery", "places", "codes", "actions",
                                    "objects"})
        places = self._numbered(table, "places", PLACE_NUMBERS, "place", "BASE_Command.Target")
        codes = self._numbered(table, "codes", CODE_NUMBERS, "code", "IR_Send.Code")
        threshold = self.number(table, "sound_threshold_db", "wiring", default=DEFAULT_THRESHOLD_DB,
                                minimum=0.0, maximum=120.0)
        battery = (self.level_ref(table["battery"], "wiring.battery") if "battery" in table else None)
        self._names = {k: n for n, k in places.items()}  # a place's number -> its name, for errors
        self._gaps: list[str] = []                     # what it does not say yet, each one line
        self._unsaid: set[tuple[int, int]] = set()     # (object, state) it gives no readings for
        seen = self._objects(self.table(table, "objects", "wiring.objects"), objects, places)
        skills = self._actions(self.table(table, "actions", "wiring.actions"), actions, places, codes)
        self._promised(objects, seen)
        self._results(actions, objects, skills, seen)
        return WiringSpec(places=tuple(places.items()), codes=tuple(codes.items()),
                          sound_threshold_db=threshold, battery=battery, skills=tuple(skills),
                          seen=seen, gaps=tuple(self._gaps))

    def _gap(self, key: str, message: str) -> None:
        """Something the wiring leaves unsaid: the world still simulates (a lab with a lamp
        added, say); the robot refuses it, with this line, before anything runs."""
        self._gaps.append(str(self.fail(key, message)))

    def _numbered(self, table: dict[str, Any], name: str, bounds: tuple[int, int], what: str,
                  signal: str) -> dict[str, int]:
        """``name = number`` entries: each a name, a number the signal carries, none shared."""
        key = f"wiring.{name}"
        out: dict[str, int] = {}
        low, high = bounds
        for n, v in self.table(table, name, key, required=False).items():
            self.ident(n, f"{key}.{n}")
            if isinstance(v, bool) or not isinstance(v, int) or not low <= v <= high:
                raise self.fail(f"{key}.{n}", f"expected the {what}'s number on the wire, a whole "
                                f"number {low}-{high} ({signal} carries no other), {got(v)}")
            other = next((o for o, k in out.items() if k == v), None)
            if other is not None:
                raise self.fail(f"{key}.{n}", f"{what}s {other!r} and {n!r} have one number, {v}: "
                                "the boards could not tell them apart")
            out[n] = v
        return out

    def _objects(self, table: dict[str, Any], objects: list[ObjectSpec],
                 places: dict[str, int]) -> tuple[tuple[Seen, ...], ...]:
        names = self._names
        for oname in table:
            self.object_ref(oname, f"wiring.objects.{oname}")
        out = []
        for oi, o in enumerate(objects):
            key = f"wiring.objects.{o.name}"
            if o.name not in table:
                self._gap("wiring.objects", f"missing {o.name!r}: how the boards tell its states "
                          f"({', '.join(o.states)}), e.g. [{key}] {o.states[0]} = {{ ... }}")
            states = self.table(table, o.name, key, required=False)
            for sname in states:
                self.state_ref(oi, sname, f"{key}.{sname}")
            seen = []
            for si, sname in enumerate(o.states):
                if sname not in states:
                    if o.name in table:
                        self._gap(key, f"missing {sname!r}: the readings that show {o.name} {sname!r}"
                                  " (at, away_from, sound, contact)")
                    self._unsaid.add((oi, si))
                    seen.append(Seen())
                    continue
                seen.append(self._seen(states[sname], f"{key}.{sname}", places))
            for i in range(len(seen)):
                for j in range(i):
                    if {(oi, i), (oi, j)} & self._unsaid:
                        continue
                    if seen[i].clash(seen[j]) is None:
                        raise self.fail(f"{key}.{o.states[i]}", (
                            f"the boards cannot tell {o.name} {o.states[j]!r} {_said(seen[j], names)} "
                            f"from {o.states[i]!r} {_said(seen[i], names)}: some readings show both"))
            out.append(tuple(seen))
        return tuple(out)

    def _seen(self, value: Any, key: str, places: dict[str, int]) -> Seen:
        if not isinstance(value, dict):
            raise self.fail(key, 'expected the readings that show it, e.g. { at = "PLACE", sound = '
                                 f'"heard" }}, {got(value)}')
        self.only(value, key, {"at", "away_from", "sound", "contact"})
        if "at" in value and "away_from" in value:
            raise self.fail(key, "expected one of at and away_from, not both")
        at = self._place(value["at"], f"{key}.at", places) if "at" in value else None
        away = self._place(value["away_from"], f"{key}.away_from", places) if "away_from" in value else None
        sound = None
        if "sound" in value:
            if value["sound"] not in SOUNDS:
                raise self.fail(f"{key}.sound", f"expected \"heard\" or \"quiet\", {got(value['sound'])}")
            sound = SOUNDS[value["sound"]]
        contact = self.boolean(value, "contact", key, default=False) if "contact" in value else None
        return Seen(at=at, away_from=away, sound=sound, contact=contact)

    def _place(self, value: Any, key: str, places: dict[str, int]) -> int:
        return self._named(value, key, places, "place", "places")

    def _named(self, value: Any, key: str, numbers: dict[str, int], what: str, table: str) -> int:
        """The number of the place or code ``value`` names."""
        if not numbers:
            raise self.fail(key, f"unknown {what}: [wiring.{table}] names none (expected NAME = number)")
        names = list(numbers)
        return numbers[names[self.one_of(value, names, key, f"{what} (of wiring.{table})")]]

    def _actions(self, table: dict[str, Any], actions: list[ActionSpec], places: dict[str, int],
                 codes: dict[str, int]) -> list[SkillKind]:
        names = [a.name for a in actions]
        for aname in table:
            self.one_of(aname, names, f"wiring.actions.{aname}", "action")
        missing = [n for n in names if n not in table]
        if missing:
            self._gap("wiring.actions", "no skill for action(s) " + ", ".join(missing)
                      + f" (expected e.g. {missing[0]} = {{ wait = true }}; skills: "
                      + ", ".join(SKILL_KEYS) + ")")
        skills = [self._skill(table[n], f"wiring.actions.{n}", places, codes) if n in table else Wait()
                  for n in names]
        sent: dict[tuple[str, int], str] = {}          # what the boards are told -> its action
        for n, k in zip(names, skills):
            told = (("the base to", k.place) if isinstance(k, GoTo | Charge)
                    else ("the IR code", k.code) if isinstance(k, IrCode) else None)
            if told is None:
                continue
            if told in sent:
                what = {v: k for k, v in (places if told[0] == "the base to" else codes).items()}
                raise self.fail(f"wiring.actions.{n}", f"actions {sent[told]!r} and {n!r} both send "
                                f"{told[0]} {what[told[1]]!r}: the boards could not tell which one runs")
            sent[told] = n
        return skills

    def _skill(self, value: Any, key: str, places: dict[str, int], codes: dict[str, int]) -> SkillKind:
        if not isinstance(value, dict):
            raise self.fail(key, f"expected {{ SKILL = ... }} (one of {', '.join(SKILL_KEYS)}), {got(value)}")
        kinds = [k for k in SKILL_KEYS if k in value]
        if len(kinds) != 1:
            raise self.fail(key, f"expected exactly one skill of {', '.join(SKILL_KEYS)}, "
                                 f"got {toml_value(value)}")
        kind = kinds[0]
        if kind == "ir":
            self.only(value, key, {"ir", "sound_after", "patience_s"})
            code = self._named(value["ir"], key + ".ir", codes, "code", "codes")
            after = value.get("sound_after")
            if after not in SOUNDS:
                raise self.fail(key + ".sound_after", "expected \"heard\" or \"quiet\": the room's sound "
                                f"once the code has worked, {got(after)}")
            return IrCode(code, SOUNDS[after], self.number(value, "patience_s", key, default=10.0,
                                                           minimum=0.0))
        self.only(value, key, {kind})
        if kind in ("go_to", "charge"):
            place = self._place(value[kind], f"{key}.{kind}", places)
            return GoTo(place) if kind == "go_to" else Charge(place)
        if value[kind] is not True:
            raise self.fail(f"{key}.{kind}", f"expected true, {got(value[kind])}")
        return Dance() if kind == "dance" else Wait()

    def _promised(self, objects: list[ObjectSpec], seen: tuple[tuple[Seen, ...], ...]) -> None:
        """Two objects' states that no readings show together (the player near and quiet, the
        music heard) must be promised apart: the robot would otherwise see the world in a
        state it is not. The scenario's own check then follows the world keeps the promise."""
        names = self._names

        def excluded(a: int, s: int, b: int, t: int) -> bool:
            return any(obj == b and t not in allowed for st, c in objects[a].seen_with if st == s
                       for obj, allowed in c.terms)

        for a, oa in enumerate(objects):
            for b in range(a + 1, len(objects)):
                ob = objects[b]
                for s, seen_s in enumerate(seen[a]):
                    for t, seen_t in enumerate(seen[b]):
                        why = seen_s.clash(seen_t)
                        if why is None or excluded(a, s, b, t) or excluded(b, t, a, s):
                            continue
                        allowed = [ob.states[k] for k, sk in enumerate(seen[b]) if sk.clash(seen_s) is None]
                        shown = toml_value(allowed[0] if len(allowed) == 1 else allowed)
                        wanted = (f"{{ {oa.states[s]} = {{ {ob.name} = {shown} }} }}"
                                  if allowed else "")
                        raise self.fail(f"wiring.objects.{oa.name}.{oa.states[s]}", (
                            f"no readings show {oa.name} {oa.states[s]!r} {_said(seen_s, names)} with "
                            f"{ob.name} {ob.states[t]!r} {_said(seen_t, names)} (the {why}): the scenario "
                            "must promise they never meet"
                            + (f", [objects.{oa.name}] seen_with = {wanted}" if wanted else "")))

    def _results(self, actions: list[ActionSpec], objects: list[ObjectSpec], skills: list[SkillKind],
                 seen: tuple[tuple[Seen, ...], ...]) -> None:
        """A go-to succeeds when the base is at its place, a charge on the contact: the states
        the action leaves its object in must show that, or the robot would fail what the
        world did."""
        names = self._names
        for a, kind in zip(actions, skills):
            if not isinstance(kind, GoTo | Charge):
                continue
            o = objects[a.obj]
            for b in a.outcomes:
                if (a.obj, b.state) in self._unsaid:
                    continue
                shown = seen[a.obj][b.state]
                ok = shown.at == kind.place if isinstance(kind, GoTo) else shown.contact is True
                if not ok:
                    what = (f'at = "{names[kind.place]}"' if isinstance(kind, GoTo) else "contact = true")
                    verb = "goes to" if isinstance(kind, GoTo) else "charges at"
                    raise self.fail(f"wiring.actions.{a.name}", (
                        f"the base {verb} {names[kind.place]!r}, but {o.name} {o.states[b.state]!r} "
                        f"after it is seen {_said(shown, names)}: expected {what} there "
                        f"(wiring.objects.{o.name}.{o.states[b.state]})"))
            if not a.outcomes:
                raise self.fail(f"wiring.actions.{a.name}", (
                    f"a {'go-to' if isinstance(kind, GoTo) else 'charge'} must leave {o.name} in a state "
                    "the boards show (its action has no 'to')"))
