"""A scenario's structure apart from its numbers: what a prior must share with its world.

Two scenarios have the same structure when they name the same objects, states, actions,
drives, levels, stimuli and events, and wire them the same way (which action is feasible
where, what it changes, what it satisfies, which conditions rates and events depend on);
durations, rates, means, weights and the personality may differ. A learner told one of them
about a world that is the other learns the numbers, never the structure.
"""

from __future__ import annotations

import hashlib
from dataclasses import replace
from typing import Any

from maggie_hw.errors import ConfigError
from maggie_hw.scenario.model import ActionSpec, Condition, Scenario, Transition


def _cond(c: Condition) -> tuple[Any, ...]:
    return tuple((obj, tuple(sorted(states))) for obj, states in c.terms)


def _trans(ts: tuple[Transition, ...]) -> tuple[Any, ...]:
    return tuple((t.obj, t.to, None if t.from_states is None else tuple(sorted(t.from_states))) for t in ts)


def structure(s: Scenario) -> dict[str, Any]:
    """The structure of ``s``, part by part (comparable with ==)."""
    return {
        "objects": tuple((o.name, o.states, tuple((st, _cond(c)) for st, c in o.seen_with))
                         for o in s.objects),
        "actions": tuple((a.name, a.obj, tuple(sorted(a.from_states)),
                          tuple((_cond(b.when), b.state) for b in a.outcomes), _trans(a.collateral),
                          tuple(li for li, _ in a.level_rates), _cond(a.succeeds_if), a.satisfies,
                          None if a.until is None else a.until.level) for a in s.actions),
        "drives": tuple((d.name, d.motivation, None if d.sensed is None else d.sensed.level)
                        for d in s.drives),
        "motivations": s.motivations,
        "stimuli": tuple((st.motivation, _cond(st.when)) for st in s.stimuli),
        "levels": tuple((lv.name, tuple(_cond(r.when) for r in lv.rates),
                         None if lv.depletion is None else (_cond(lv.depletion.unless),
                                                            _trans(lv.depletion.transitions)))
                        for lv in s.levels),
        "events": tuple((ev.name, _cond(ev.while_), _trans(ev.transitions)) for ev in s.events),
    }


def structure_digest(s: Scenario) -> str:
    """sha256 of the structure alone: equal for scenarios that differ only in their numbers."""
    return hashlib.sha256(repr(structure(s)).encode()).hexdigest()


def check_same_structure(world: Scenario, prior: Scenario) -> None:
    """Raise ConfigError naming the first part in which ``prior`` is not ``world``'s structure."""
    a, b = structure(world), structure(prior)
    for part in a:
        if a[part] != b[part]:
            raise ConfigError(f"the prior {prior.name!r} ({prior.source}) does not have the structure "
                              f"of the world {world.name!r} ({world.source}): its {part} differ; a prior "
                              "may change numbers only")


# -- what matters: the objects a drive, a level or a stimulus can depend on ---------------------
def _objects(c: Condition) -> set[int]:
    return {obj for obj, _ in c.terms}


def relevant_objects(s: Scenario) -> tuple[int, ...]:
    """The objects whose states can matter to any drive, level or stimulus, in index order.

    Read directly: the objects stimuli, level rates and depletions depend on, and those
    whose actions satisfy a drive, move a level or run until one is reached. Then, until
    nothing more is added: an object whose action sets a relevant object, the objects the
    conditions of a relevant object's actions read (its outcomes, its success), and the
    objects the condition of an event that sets a relevant object reads. Anything else —
    a lamp that only switches itself — changes nothing any need depends on: its actions
    only let time pass."""
    keep: set[int] = set()
    for st in s.stimuli:
        keep |= _objects(st.when)
    for lv in s.levels:
        for rate in lv.rates:
            keep |= _objects(rate.when)
        if lv.depletion is not None:
            keep |= _objects(lv.depletion.unless) | {t.obj for t in lv.depletion.transitions}
    for a in s.actions:
        if a.satisfies or a.level_rates or a.until is not None:
            keep.add(a.obj)
    grown = True
    while grown:
        before = len(keep)
        for a in s.actions:
            if a.obj in keep:
                keep |= _objects(a.succeeds_if)
                for outcome in a.outcomes:
                    keep |= _objects(outcome.when)
            elif any(t.obj in keep for t in a.collateral):
                keep.add(a.obj)
        for ev in s.events:
            if any(t.obj in keep for t in ev.transitions):
                keep |= _objects(ev.while_)
        grown = len(keep) > before
    return tuple(sorted(keep))


def restrict(s: Scenario, keep: tuple[int, ...]) -> Scenario:
    """``s`` with only the objects ``keep`` (and their actions), everything re-indexed; what
    set a dropped object is dropped with it. For ``relevant_objects``: the world as its
    needs see it."""
    if keep == tuple(range(len(s.objects))):
        return s
    new = {old: i for i, old in enumerate(keep)}

    def cond(c: Condition) -> Condition:
        missing = _objects(c) - set(new)
        if missing:
            raise ConfigError(f"cannot leave out {', '.join(s.objects[m].name for m in sorted(missing))}: "
                              "a condition kept reads it")
        return Condition(tuple((new[obj], states) for obj, states in c.terms))

    def trans(ts: tuple[Transition, ...]) -> tuple[Transition, ...]:
        return tuple(replace(t, obj=new[t.obj]) for t in ts if t.obj in new)

    actions: list[ActionSpec] = []
    objects = []
    for old in keep:
        o = s.objects[old]
        indices = []
        for g in o.actions:
            a = s.actions[g]
            indices.append(len(actions))
            actions.append(replace(a, index=len(actions), obj=new[old],
                                   outcomes=tuple(replace(b, when=cond(b.when)) for b in a.outcomes),
                                   collateral=trans(a.collateral), succeeds_if=cond(a.succeeds_if)))
        objects.append(replace(o, actions=tuple(indices)))
    levels = tuple(replace(lv, rates=tuple(replace(r, when=cond(r.when)) for r in lv.rates),
                           depletion=None if lv.depletion is None else replace(
                               lv.depletion, unless=cond(lv.depletion.unless),
                               transitions=trans(lv.depletion.transitions)))
                   for lv in s.levels)
    events = tuple(replace(ev, while_=cond(ev.while_), transitions=trans(ev.transitions))
                   for ev in s.events if any(t.obj in new for t in ev.transitions))
    digest = hashlib.sha256(f"{s.digest} restricted to {keep}".encode()).hexdigest()
    return replace(s, name=f"{s.name} (relevant objects)", digest=digest, objects=tuple(objects),
                   wiring=None,                 # a planning view, never on the boards
                   actions=tuple(actions),
                   stimuli=tuple(replace(st, when=cond(st.when)) for st in s.stimuli),
                   levels=levels, events=events)
