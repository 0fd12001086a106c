"""Events far more often than their law allows: the world's surprises found by their statistics.

The scenario says an event (the CD ends) comes at random, memoryless with mean ``mean_s``,
while its condition holds — so a move it makes is no surprise whenever it is seen. But the
robot can count: the runs of each skill (and the stretches between skills) in which an
event's move was seen, and the time the event's condition held there (the exposure). More
such runs than the law allows at that exposure — a Poisson count of mean rate x exposure,
at least the runs it expects the event in; its upper tail below ``ALPHA`` — is the world
doing what the scenario does not say: "music listening -> not_listening during charge 24 of
24 times; its event (the CD ends) explains 0.6". Runs, not moves, are counted: a sensor that
flickers at its threshold shows one end of the music twice.

The rate a skill's runs are held to is the larger of the scenario's and the event's own rate over
all the other skills: an event merely more frequent than the scenario says (a number off)
is more frequent everywhere, and is the estimator's to measure, not a surprise.

Fed one stretch of robot time at a time (``lived``): a skill's run, with the moves seen
while it ran and those seen between it and the skill before. The robot feeds it as it goes
(``RobotEnv``), ``maggie calibrate`` from a decision log's rows.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

from maggie_hw.scenario.model import Scenario

ALPHA = 1e-6          # a count whose chance under the event's law is below this is unexpected:
                      # over 20 (event, skill) pairs tested at each of 2,500 skills a day, one
                      # false alarm in some 50 robot-days of an unchanging world
MIN_COUNT = 3         # fewer runs than this are never a pattern
IDLE = "idle"

Move = tuple[int, int, float]          # (object, the state it went to, robot time it was seen)


def poisson_tail(k: int, mu: float) -> float:
    """P(X >= k) for X Poisson with mean ``mu`` (1 for k <= 0)."""
    if k <= 0:
        return 1.0
    if mu <= 0:
        return 0.0
    if k <= mu:                         # far from tiny: one less the k terms below
        below = sum(math.exp(-mu + i * math.log(mu) - math.lgamma(i + 1)) for i in range(k))
        return max(0.0, 1.0 - below)
    log_term = -mu + k * math.log(mu) - math.lgamma(k + 1)
    total, term, i = 0.0, 1.0, k
    while term > 1e-17 * total or total == 0.0:
        total += term
        i += 1
        term *= mu / i
    return min(1.0, math.exp(log_term) * total)


@dataclass
class Seen:
    """An event under one running skill (or between skills): how long its condition held,
    in how many stretches, and the moves of it seen."""

    exposure_s: float = 0.0
    stretches: int = 0                 # stretches in which its condition held
    hit: int = 0                       # ... in which one of its moves was seen
    count: int = 0
    first_s: float = math.inf
    moves: Counter[tuple[int, int, int]] = field(default_factory=Counter)   # (object, from, to)


class EventExcess:
    """Each event's moves and exposure by what ran, and the pairs far above the event's law."""

    def __init__(self, scenario: Scenario) -> None:
        self.scenario = scenario
        # what an action's own result and collateral changes make: no event's doing
        self.own: dict[int, set[tuple[int, int, int]]] = {}
        for a in scenario.actions:
            made = {(a.obj, s, o.state) for o in a.outcomes for s in a.from_states if s != o.state}
            made |= {(t.obj, s, t.to) for t in a.collateral
                     for s in range(len(scenario.objects[t.obj].states))
                     if s != t.to and (t.from_states is None or s in t.from_states)}
            self.own[a.index] = made
        self.seen: dict[tuple[int, str], Seen] = {}
        self._last: tuple[float, tuple[int, ...], int | None] | None = None   # end, states, action

    def lived(self, start_states: Sequence[int], action: int | None, start_s: float, end_s: float,
              moves: Sequence[Move], end_states: Sequence[int]) -> None:
        """A skill ``action`` ran from ``start_s`` to ``end_s`` (robot time), begun in
        ``start_states``; ``moves`` are those seen since the skill before ended (the ones
        before ``start_s`` were between the two)."""
        if self._last is not None:
            last_end, last_states, last_action = self._last
            between = [m for m in moves if m[2] < start_s]
            self._stretch(last_states, None, last_action, last_end, start_s, between)
        self._stretch(tuple(start_states), action, action, start_s, end_s,
                      [m for m in moves if m[2] >= start_s])
        self._last = (end_s, tuple(end_states), action)

    def _stretch(self, states: Sequence[int], action: int | None, explains: int | None,
                 start_s: float, end_s: float, moves: Sequence[Move]) -> None:
        during = IDLE if action is None else self.scenario.actions[action].name
        own = self.own.get(explains, set()) if explains is not None else set()
        now, t = list(states), start_s
        held = [False] * len(self.scenario.events)
        hit = [False] * len(self.scenario.events)
        for obj, to, when in sorted(moves, key=lambda m: m[2]):
            when = min(max(when, t), end_s)
            self._expose(now, when - t, during, held)
            frm = now[obj]
            if frm != to and (obj, frm, to) not in own:
                for ei, ev in enumerate(self.scenario.events):
                    if ev.while_.holds(now) and any(tr.obj == obj and tr.to == to and (
                            tr.from_states is None or frm in tr.from_states) for tr in ev.transitions):
                        s = self.seen.setdefault((ei, during), Seen())
                        s.count += 1
                        s.first_s = min(s.first_s, when)
                        s.moves[(obj, frm, to)] += 1
                        hit[ei] = True
            now[obj] = to
            t = when
        self._expose(now, end_s - t, during, held)
        for ei in range(len(self.scenario.events)):
            if held[ei]:
                s = self.seen.setdefault((ei, during), Seen())
                s.stretches += 1
                s.hit += int(hit[ei])

    def _expose(self, states: Sequence[int], dt: float, during: str, held: list[bool]) -> None:
        for ei, ev in enumerate(self.scenario.events):
            if dt > 0 and ev.while_.holds(states):
                self.seen.setdefault((ei, during), Seen()).exposure_s += dt
                held[ei] = True

    def unexpected(self) -> list[dict[str, Any]]:
        """The (event, skill) pairs seen far more often than the event's law allows (JSON-ready)."""
        out = []
        for (ei, during), s in self.seen.items():
            if s.hit < MIN_COUNT or s.exposure_s <= 0:
                continue
            ev = self.scenario.events[ei]
            elsewhere = [o for (e, d), o in self.seen.items() if e == ei and d != during]
            other_s = sum(o.exposure_s for o in elsewhere)
            rate = max(1.0 / ev.mean_s, sum(o.hit for o in elsewhere) / other_s if other_s > 0 else 0.0)
            expected = rate * s.exposure_s
            p = poisson_tail(s.hit, expected)
            if p >= ALPHA:
                continue
            (obj, frm, to), _ = s.moves.most_common(1)[0]
            o = self.scenario.objects[obj]
            out.append({"object": o.name, "from": o.states[frm], "to": o.states[to], "during": during,
                        "count": s.count, "first_s": s.first_s, "event": ev.name, "runs": s.stretches,
                        "runs_seen": s.hit, "expected": expected, "chance": p})
        return out


def said(u: dict[str, Any]) -> str:
    """One unexpected pair in words."""
    return (f"{u['object']} {u['from']} -> {u['to']} during {u['during']} {u['runs_seen']} of "
            f"{u['runs']} times; its event ({u['event']}) explains {u['expected']:.1f}")
