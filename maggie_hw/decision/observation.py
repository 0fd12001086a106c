"""What the decision system perceives of the world at a decision point.

Both the fast simulated lab and the robot stack over CAN hand the decision system this
same record: one state index per object (the external state, eq 5), the drive values
(from which it computes the inner state itself) and the levels it can read (the battery).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from maggie_hw.scenario.model import StateVector


@dataclass(frozen=True)
class Observation:
    states: StateVector
    drives: tuple[float, ...]
    time_s: float = 0.0
    levels: tuple[float, ...] = ()     # every level of the scenario, in its order (the battery)


Reading = tuple[int, float, float]     # (level, robot time, what its board read)
Move = tuple[int, int, float]          # (object, the state it went to, robot time it was seen)
MAX_READINGS = 256                     # per level and skill: a long charge is thinned evenly


@dataclass(frozen=True)
class Experience:
    """One skill that ran, as the robot lived it: what a model of the world is fitted to.

    ``readings`` are the levels' readings its boards reported while it ran, each at the time
    it was taken, with the last one taken before it began (empty where the robot only read
    the levels at the decision points). ``follows``: it began where the previous record
    ended — no skill ran between them that is not a record (one canceled, say), so the
    levels' course runs on from one to the next. ``moves``: each change of an object's state
    seen since the previous record ended, at the time it was seen (the robot's perception,
    the simulated world's own log), in order; None where it is not known (a record kept
    before they were), and the estimator then knows a change only between two decisions."""

    action: int
    before: Observation
    after: Observation
    status: str
    depleted: bool
    readings: tuple[Reading, ...] = ()
    follows: bool = False
    moves: tuple[Move, ...] | None = None


def kept_readings(readings: Sequence[Reading]) -> tuple[Reading, ...]:
    """At most ``MAX_READINGS`` of each level's readings, evenly spaced, first and last kept."""
    by_level: dict[int, list[Reading]] = {}
    for r in readings:
        by_level.setdefault(r[0], []).append(r)
    if all(len(rs) <= MAX_READINGS for rs in by_level.values()):
        return tuple(readings)
    out: list[Reading] = []
    for rs in by_level.values():
        n = len(rs)
        if n <= MAX_READINGS:
            out.extend(rs)
        else:
            out.extend(rs[round(i * (n - 1) / (MAX_READINGS - 1))] for i in range(MAX_READINGS))
    out.sort(key=lambda r: (r[1], r[0]))
    return tuple(out)


def _observation(o: Observation) -> dict[str, Any]:
    return {"states": list(o.states), "drives": list(o.drives), "time_s": o.time_s,
            "levels": list(o.levels)}


def _from(d: dict[str, Any]) -> Observation:
    return Observation(tuple(int(x) for x in d["states"]), tuple(float(x) for x in d["drives"]),
                       float(d["time_s"]), tuple(float(x) for x in d["levels"]))


def experience_entry(e: Experience) -> dict[str, Any]:
    """An experience record as a journal field (floats as JSON keeps them: exactly)."""
    entry = {"action": e.action, "before": _observation(e.before), "after": _observation(e.after),
             "status": e.status, "depleted": e.depleted, "follows": e.follows}
    if e.readings:
        entry["readings"] = [list(r) for r in e.readings]
    if e.moves is not None:
        entry["moves"] = [list(m) for m in e.moves]
    return entry


def experience_from(d: dict[str, Any]) -> Experience:
    """The record of a journal field (a line written before readings were kept has none)."""
    readings = tuple((int(li), float(t), float(y)) for li, t, y in d.get("readings", ()))
    moves = None if d.get("moves") is None else tuple((int(o), int(to), float(t)) for o, to, t in d["moves"])
    return Experience(int(d["action"]), _from(d["before"]), _from(d["after"]), str(d["status"]),
                      bool(d["depleted"]), readings, bool(d.get("follows", False)), moves)
