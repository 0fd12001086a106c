"""No hidden state by accident: can the world reach a state the robot cannot tell apart?

The robot tells some states apart only by another object's state: near the player it knows
the CD is on only because it hears music. A scenario says so with ``seen_with`` (``near_on``
is only ever seen with the music ``listening``). This module explores every state the world
can be in at a decision point and names one where such a promise is broken — the CD that
ends during ``play`` while the player still comes out ``near_on``, which the robot would see
as ``near_off`` and press play again.

What the world can do by itself is followed: an action's collateral transitions when it
starts, any events while it runs (in any order, any number), its own result when its timed
part ends, a failure by itself (nothing happens) and a depletion (its rescue). An operator
cutting a skill short is not "by accident" and is not followed.

Only the objects the promises can depend on are explored (the closure of what sets them
and what those transitions read), so a world of a thousand lamps is checked as fast as the
lab; beyond ``MAX_STATES`` joint states the check gives up and says nothing.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Iterable

from maggie_hw.scenario.model import Condition, Scenario, Transition

MAX_STATES = 200_000

State = tuple[int, ...]


def _objects(c: Condition) -> set[int]:
    return {obj for obj, _ in c.terms}


def _sets(ts: Iterable[Transition]) -> set[int]:
    return {t.obj for t in ts}


def _watched(s: Scenario) -> list[int]:
    """The objects the promises depend on: their own, what their conditions read, and then,
    until nothing is added, what any transition setting one of them reads."""
    keep: set[int] = set()
    for i, o in enumerate(s.objects):
        if o.seen_with:
            keep.add(i)
            for _, cond in o.seen_with:
                keep |= _objects(cond)
    grown = True
    while grown:
        before = len(keep)
        for a in s.actions:
            touches = _sets(a.collateral) | ({a.obj} if a.outcomes else set())
            if touches & keep:
                keep.add(a.obj)
                for b in a.outcomes:
                    keep |= _objects(b.when)
        for ev in s.events:
            if _sets(ev.transitions) & keep:
                keep |= _objects(ev.while_)
        for lv in s.levels:
            if lv.depletion is not None and _sets(lv.depletion.transitions) & keep:
                keep |= _objects(lv.depletion.unless)
        grown = len(keep) > before
    return sorted(keep)


class _Explorer:
    def __init__(self, s: Scenario, objects: list[int], failing: set[int]) -> None:
        self.s = s
        self.objects = objects
        self.pos = {o: i for i, o in enumerate(objects)}
        self.failing = failing

    def holds(self, c: Condition, st: State) -> bool | None:
        """Whether ``c`` holds in ``st``; None when it reads an object not explored."""
        for obj, allowed in c.terms:
            if obj not in self.pos:
                return None
            if st[self.pos[obj]] not in allowed:
                return False
        return True

    def apply(self, ts: Iterable[Transition], st: State) -> State:
        out = list(st)
        for t in ts:
            p = self.pos.get(t.obj)
            if p is not None and (t.from_states is None or out[p] in t.from_states):
                out[p] = t.to
        return tuple(out)

    def by_itself(self, start: State) -> dict[tuple[State, bool], str]:
        """Every (state, whether a depletion happened) reachable from ``start`` by events and
        depletions, with how."""
        seen = {(start, False): ""}
        todo = deque([(start, False)])
        while todo:
            st, depleted = todo.popleft()
            moves = [(ev.while_, ev.transitions, f"the event {ev.name}", False) for ev in self.s.events]
            moves += [(lv.depletion.unless, lv.depletion.transitions, f"{lv.name} depleted", True)
                      for lv in self.s.levels if lv.depletion is not None]
            for cond, ts, why, depletes in moves:
                held = self.holds(cond, st)
                # an event may fire while its condition holds; a depletion unless `unless` does
                if (held is True) if depletes else (held is False):
                    continue
                nxt = (self.apply(ts, st), depleted or depletes)
                if nxt not in seen:
                    seen[nxt] = (seen[(st, depleted)] + ", " if seen[(st, depleted)] else "") + why
                    todo.append(nxt)
        return seen

    def outcome(self, a_index: int, st: State) -> State:
        a = self.s.actions[a_index]
        p = self.pos.get(a.obj)
        if p is None:
            return st
        for b in a.outcomes:
            if self.holds(b.when, st) is not False:     # unknown: this branch may be taken
                out = list(st)
                out[p] = b.state
                return tuple(out)
        return st

    def after(self, a_index: int, st: State) -> list[tuple[State, str]]:
        """Decision states after running action ``a_index`` from ``st``, with how."""
        a = self.s.actions[a_index]
        out: list[tuple[State, str]] = []
        for (mid, depleted), why in self.by_itself(self.apply(a.collateral, st)).items():
            how = a.name + (f", {why} during it" if why else "")
            if depleted:                                 # the action failed: no own result
                out.append((mid, how))
                continue
            end = self.outcome(a_index, mid)
            if a.until is not None:                      # it goes on: more may happen
                out.extend((e, how + (f", then {w}" if w else ""))
                           for (e, _), w in self.by_itself(end).items())
            else:
                out.append((end, how))
        if a_index in self.failing:
            out.extend((e, f"{a.name} failing by itself" + (f", then {w}" if w else ""))
                       for (e, _), w in self.by_itself(st).items())
        return out

    def feasible(self, st: State) -> list[int]:
        out = []
        for a in self.s.actions:
            p = self.pos.get(a.obj)
            if p is None or st[p] in a.from_states:
                out.append(a.index)
        return out


def broken_promise(s: Scenario, failing: Iterable[int] = ()) -> tuple[str, str] | None:
    """(object name, what breaks its ``seen_with``) for a decision state the world can reach
    against a promise, or None. ``failing``: actions that may fail by themselves (the
    scenario's own failure probabilities are added)."""
    objects = _watched(s)
    if not objects:
        return None
    size = 1
    for o in objects:
        size *= len(s.objects[o].states)
    if size > MAX_STATES:
        return None
    fails = set(failing) | {a.index for a in s.actions if a.variation.failure_probability > 0}
    ex = _Explorer(s, objects, fails)
    start = tuple(s.objects[o].initial for o in objects)
    parent: dict[State, tuple[State | None, str]] = {start: (None, "the start")}
    todo = deque([start])
    while todo:
        st = todo.popleft()
        for i, o in enumerate(objects):
            spec = s.objects[o]
            for state, cond in spec.seen_with:
                if st[i] == state and ex.holds(cond, st) is False:
                    shown = ", ".join(f"{s.objects[p].name} {s.objects[p].states[st[ex.pos[p]]]!r}"
                                      for p in sorted(_objects(cond)))
                    promised = " and ".join(
                        f"{s.objects[obj].name} " + " or ".join(repr(s.objects[obj].states[k])
                                                               for k in sorted(allowed))
                        for obj, allowed in cond.terms)
                    return spec.name, (f"the world can reach {spec.name} {spec.states[state]!r} with "
                                       f"{shown} ({parent[st][1]}): the robot would take it for "
                                       f"another state, {spec.states[state]!r} being seen only with "
                                       f"{promised}")
        for a in ex.feasible(st):
            for nxt, how in ex.after(a, st):
                if nxt not in parent:
                    parent[nxt] = (st, how)
                    todo.append(nxt)
    return None
