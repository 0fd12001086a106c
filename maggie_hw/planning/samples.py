"""What the robot's experience shows of each of a world's numbers, sorted record by record as
it comes (once: the cost of an estimate does not grow with a long life): each action's
lengths and runs that failed by themselves, the drives' growth, plateaus and satisfaction
episodes, the events' exposures, each level's readings (``level_fit.LevelTrack``).
``estimator.Estimator`` combines them with the prior.

What is kept is bounded in time, so that neither a robot's memory nor its state grows with its
age: measurements older than ``memory_h`` are forgotten, a level's readings older than its
fits and tests for change look (``readings_horizon_h`` and a ``change_window_h`` before it).
``state`` is all of it, JSON-ready and exact: a robot's snapshot keeps it, and ``restore``
gives an estimator that goes on exactly as the one it was taken from.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from typing import Any

from maggie_hw.decision.observation import Experience
from maggie_hw.planning.estimates import Change, mean_se
from maggie_hw.planning.level_fit import LevelTrack
from maggie_hw.scenario.model import ActionSpec, Scenario
from maggie_hw.vocabulary import FAILED, SUCCEEDED

EPS = 1e-6
GAPS_KEPT = 2000                # the latest times between readings: the gauge's period, as seen
CHANGES_KEPT = 200              # the latest changes found
FORGET_EVERY = 64               # records between two looks for what is too old to keep
# the measurements by number, each a list of tuples whose first item is the robot time they end
SAMPLE_LISTS = ("_durations", "_runs", "_failing", "_until", "_plateau", "_growth", "_episodes",
                "_hits", "_exact", "_misses")


def own_moves(a: ActionSpec) -> set[tuple[int, int]]:
    """The (object, state) changes action ``a`` makes itself: its outcomes and collateral."""
    out = {(a.obj, o.state) for o in a.outcomes}
    return out | {(tr.obj, tr.to) for tr in a.collateral}


def _triple(x: Sequence[Any]) -> tuple[float, float, int]:
    return float(x[0]), float(x[1]), int(x[2])


def _apply(states: Sequence[int], transitions: Sequence) -> list[int]:
    out = list(states)
    for tr in transitions:
        tr.apply(out)
    return out


class Samples:
    """The measurements of ``prior``'s numbers so far: ``add`` sorts one record into them."""

    def __init__(self, prior: Scenario, strength: float | None = None,
                 horizon_h: float | None = None, memory_h: float | None = None) -> None:
        self.prior = prior
        settings = prior.personality.model_based
        self.n0 = settings.prior_strength if strength is None else strength
        # a level's rates from the last hours of readings only: each estimate refits them, and
        # a robot that lives for weeks must not plan slower every day (0: all, as calibrate)
        self.horizon_s = (settings.readings_horizon_h if horizon_h is None else horizon_h) * 3600.0
        self.change_z = settings.change_z
        self.change_min = settings.change_min
        self.window_s = settings.change_window_h * 3600.0
        self.together = settings.change_together
        # measurements kept (0: all); a level's readings kept for its fits and tests of change
        self.memory_s = (settings.memory_h if memory_h is None else memory_h) * 3600.0
        self.readings_kept_s = self.horizon_s + self.window_s if self.horizon_s > 0 else 0.0
        self.world_since = -math.inf             # a change of the whole world: all forget
        self.records = 0
        self.now = 0.0
        self._durations: dict[int, list[tuple[float, float]]] = {}
        self._runs: dict[int, list[tuple[float, bool]]] = {}     # action -> (t, failed by itself)
        self._failing: dict[int, list[tuple[float, float]]] = {}  # action -> (t, length) of those
        self._until: dict[int, list[tuple[float, int, float, float]]] = {}
        self._plateau: dict[int, list[tuple[float, float]]] = {}
        self._growth: dict[int, list[tuple[float, float, float, float]]] = {}
        self._episodes: dict[int, list[tuple[float, float, float]]] = {}
        self._since_satisfied: dict[int, float] = {}
        # an event's exposures: ended by it between two decisions (interval-censored), ended by
        # it when it was seen (exact), not ended by it (censored)
        self._hits: dict[int, list[tuple[float, float]]] = {}
        self._exact: dict[int, list[tuple[float, float]]] = {}
        self._misses: dict[int, list[tuple[float, float]]] = {}
        # where the last record ended: its time, object states and action (an exposure runs on
        # across records that follow one another)
        self._last: tuple[float, tuple[int, ...], int] | None = None
        self._own = [own_moves(a) for a in prior.actions]
        self._tracks = [LevelTrack(prior, i) for i in range(len(prior.levels))]
        self._gaps: dict[int, deque[float]] = {}                 # level -> time between readings
        self.since: dict[str, float] = {}                        # number -> forgotten before
        self.changes: list[Change] = []                          # the changes seen, in order

    # -- what is kept ------------------------------------------------------------------------
    def state(self) -> dict[str, Any]:
        """Everything this holds, JSON-ready (Python's JSON keeps every float exactly)."""
        return {"records": self.records, "now": self.now, "world_since": self.world_since,
                "since": dict(self.since),
                "changes": [[c.time_s, c.key, list(c.recent), list(c.old), c.since_s] for c in self.changes],
                "since_satisfied": [[k, v] for k, v in self._since_satisfied.items()],
                "gaps": [[k, list(v)] for k, v in self._gaps.items()],
                "samples": {name: [[k, [list(x) for x in v]] for k, v in getattr(self, name).items()]
                            for name in SAMPLE_LISTS},
                "tracks": [track.state() for track in self._tracks],
                "last": None if self._last is None else [self._last[0], list(self._last[1]), self._last[2]]}

    def restore(self, state: dict[str, Any]) -> None:
        """Hold what ``state`` (of ``state()``, for this prior) says."""
        self.records, self.now = int(state["records"]), float(state["now"])
        self.world_since = float(state["world_since"])
        self.since = {str(k): float(v) for k, v in state["since"].items()}
        self.changes = [Change(float(t), str(k), _triple(r), _triple(o), float(since))
                        for t, k, r, o, since in state["changes"]]
        self._since_satisfied = {int(k): float(v) for k, v in state["since_satisfied"]}
        self._gaps = {int(k): deque((float(x) for x in v), maxlen=GAPS_KEPT) for k, v in state["gaps"]}
        for name in SAMPLE_LISTS:
            setattr(self, name, {int(k): [tuple(x) for x in v] for k, v in state["samples"][name]})
        if len(state["tracks"]) != len(self._tracks):
            raise ValueError(f"{len(state['tracks'])} levels, the scenario has {len(self._tracks)}")
        for track, kept in zip(self._tracks, state["tracks"]):
            track.restore(kept)
        last = state.get("last")
        self._last = None if last is None else (float(last[0]), tuple(int(x) for x in last[1]), int(last[2]))

    def _forget(self) -> None:
        """Drop what is older than it is kept for (every ``FORGET_EVERY`` records)."""
        if self.memory_s > 0:
            cut = self.now - self.memory_s
            for name in SAMPLE_LISTS:
                for values in getattr(self, name).values():
                    if values and values[0][0] < cut:
                        values[:] = [v for v in values if v[0] >= cut]
        if self.readings_kept_s > 0:
            for track in self._tracks:
                track.forget_before(self.now - self.readings_kept_s)
        del self.changes[:-CHANGES_KEPT]

    # -- sorting one record --------------------------------------------------------------------
    def add(self, e: Experience) -> None:
        self.records += 1
        s = self.prior
        a = s.actions[e.action]
        t1 = e.after.time_s
        self.now = max(self.now, t1)
        if self.records % FORGET_EVERY == 0:
            self._forget()
        for di in range(len(s.drives)):                 # satisfaction episodes: in time order
            d = e.after.drives[di]
            if di in self._since_satisfied and d > EPS:
                if not self._satisfied(e, di):
                    self._episodes.setdefault(di, []).append(
                        (t1, e.after.time_s - self._since_satisfied[di], d))
                del self._since_satisfied[di]
            if self._satisfied(e, di):
                self._since_satisfied[di] = e.after.time_s
        dt = e.after.time_s - e.before.time_s
        during = self._during(e)
        if e.moves is None or dt <= 0 or e.depleted:
            self._last = None if e.depleted else (t1, tuple(e.after.states), e.action)
        for li, track in enumerate(self._tracks):
            timed = None
            if a.until is not None and a.until.level == li:
                timed = self._longest_timed_part(a)
            track.add(e, during, timed)
            times = sorted(t for lv, t, _ in e.readings if lv == li)
            self._gaps.setdefault(li, deque(maxlen=GAPS_KEPT)).extend(
                b - c for b, c in zip(times[1:], times) if b > c)
        if dt <= 0 or e.depleted:
            return
        by_itself = self._failed_by_itself(a, e)
        if by_itself:                    # it may take its own time to show: not a duration
            self._failing.setdefault(a.index, []).append((t1, dt))
        elif a.until is None:
            self._durations.setdefault(a.index, []).append((t1, dt))
        elif e.status == SUCCEEDED:
            self._until.setdefault(a.index, []).extend((t1, *run) for run in self._until_run(a, e))
        self._runs.setdefault(a.index, []).append((t1, by_itself))
        for di, drive in enumerate(s.drives):
            if drive.sensed is not None:
                continue
            d0, d1 = e.before.drives[di], e.after.drives[di]
            if self._satisfied(e, di) or d0 <= EPS:
                continue
            if abs(d1 - d0) < 1e-9:
                self._plateau.setdefault(di, []).append((t1, d1))
            elif d1 > d0:
                self._growth.setdefault(di, []).append((t1, d1 - d0, dt, d1))
        if e.moves is not None:
            self._exposed_as_seen(e)
            return
        nothing = e.status == FAILED and tuple(e.after.states) == tuple(e.before.states)
        for ei, ev in enumerate(s.events):
            if nothing or not ev.while_.holds(during) or not ev.while_.holds(self._outcome(a, during)):
                # not exposed, or the skill itself ends the condition; or it failed with
                # nothing changed: by itself (no exposure) or by the event (a hit), unseen which
                continue
            (self._misses if ev.while_.holds(e.after.states) else self._hits).setdefault(
                ei, []).append((t1, dt))

    def _exposed_as_seen(self, e: Experience) -> None:
        """Each event's exposure through a record whose changes were seen as they came: from
        where its condition held (the last record's end, when this one follows it) to the
        change that ended it — the event's own, seen then (an exact time), or the skill's own
        or another's (censored there) — or to the record's end (censored)."""
        s = self.prior
        t0, t1 = e.before.time_s, e.after.time_s
        last = self._last if e.follows else None
        start, states, before = (last[0], last[1], last[2]) if last is not None and last[0] <= t0 + EPS \
            else (t0, tuple(e.before.states), None)
        moves = sorted((m for m in e.moves or () if m[2] >= start - EPS), key=lambda m: m[2])
        for ei, ev in enumerate(s.events):
            cond = ev.while_
            makes = {(tr.obj, tr.to) for tr in ev.transitions}
            cur = list(states)
            held = start if cond.holds(cur) else None
            for obj, to, t in moves:
                cur[obj] = to
                if held is not None and not cond.holds(cur):
                    own = self._own[e.action] if t >= t0 - EPS else \
                        (self._own[before] if before is not None else set())
                    kept = self._exact if (obj, to) in makes and (obj, to) not in own else self._misses
                    kept.setdefault(ei, []).append((t, t - held))
                    held = None
                elif held is None and cond.holds(cur):
                    held = t
            if held is not None and t1 > held:
                self._misses.setdefault(ei, []).append((t1, t1 - held))
        self._last = (t1, tuple(e.after.states), e.action)

    def _failed_by_itself(self, a: ActionSpec, e: Experience) -> bool:
        """A failure nothing explains: not its success condition (the music that stopped
        during a dance changed the world); nothing at all happened, or the condition holds."""
        if e.status != FAILED:
            return False
        return tuple(e.after.states) == tuple(e.before.states) or a.succeeds_if.holds(e.after.states)

    def _longest_timed_part(self, a: ActionSpec) -> float:
        """An upper bound of the timed part of an ``until`` action: past it, its level is
        surely under the rule of the states it ends in."""
        spread = max(a.variation.spread, self._spread_of(a.index))
        return a.duration_s * (1.0 + 4.0 * spread) * 1.5 + 5.0

    def _spread_of(self, action: int) -> float:
        xs = [x for _, x in self._durations.get(action, [])]
        if len(xs) < 3:
            return 0.0
        m, se, n = mean_se(xs)
        return se * math.sqrt(n) / m if m > 0 else 0.0

    def _during(self, e: Experience) -> list[int]:
        """The object states while the skill ran: after its collateral transitions."""
        return _apply(e.before.states, self.prior.actions[e.action].collateral)

    @staticmethod
    def _outcome(a: ActionSpec, during: list[int]) -> list[int]:
        out = list(during)
        for branch in a.outcomes:
            if branch.when.holds(out):
                out[a.obj] = branch.state
                break
        return out

    def _until_run(self, a: ActionSpec, e: Experience) -> list[tuple[int, float, float]]:
        """(rule index of the rest, level still to gain, total length) of a success of an
        action that runs until a level target; none when its timed part met the target."""
        until = a.until
        assert until is not None
        li = until.level
        if not e.before.levels or e.before.levels[li] + dict(a.level_rates).get(li, 0.0) * a.duration_s \
                >= until.at_least:
            return []
        lv = self.prior.levels[li]
        ri = next((k for k, r in enumerate(lv.rates) if r.when.holds(e.after.states)), -1)
        return [(ri, until.at_least - e.before.levels[li], e.after.time_s - e.before.time_s)]

    def _satisfied(self, e: Experience, di: int) -> bool:
        return e.status == SUCCEEDED and di in self.prior.actions[e.action].satisfies
