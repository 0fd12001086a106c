"""A scenario's structure apart from its numbers: what a prior must share with its world.

Two scenarios have the same structure when they name the same objects, states, actions,
drives, levels, stimuli and events, and wire them the same way (which action is feasible
where, what it changes, what it satisfies, which conditions rates and events depend on);
durations, rates, means, weights and the personality may differ. A learner told one of them
about a world that is the other learns the numbers, never the structure.
"""

from __future__ import annotations

from typing import Any

from maggie_hw.errors import ConfigError
from maggie_hw.scenario.model import Condition, Scenario, Transition


def _cond(c: Condition) -> tuple[Any, ...]:
    return tuple((obj, tuple(sorted(states))) for obj, states in c.terms)


def _trans(ts: tuple[Transition, ...]) -> tuple[Any, ...]:
    return tuple((t.obj, t.to, None if t.from_states is None else tuple(sorted(t.from_states))) for t in ts)


def structure(s: Scenario) -> dict[str, Any]:
    """The structure of ``s``, part by part (comparable with ==)."""
    return {
        "objects": tuple((o.name, o.states) for o in s.objects),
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


def check_same_structure(world: Scenario, prior: Scenario) -> None:
    """Raise ConfigError naming the first part in which ``prior`` is not ``world``'s structure."""
    a, b = structure(world), structure(prior)
    for part in a:
        if a[part] != b[part]:
            raise ConfigError(f"the prior {prior.name!r} ({prior.source}) does not have the structure "
                              f"of the world {world.name!r} ({world.source}): its {part} differ; a prior "
                              "may change numbers only")
