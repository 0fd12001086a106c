"""The simulated world: a scenario run as one model in continuous time.

One ``World`` holds everything the robot can be in relation to (object states), its
continuous levels (the battery), its drives and the spontaneous events (a CD that ends).
It is driven two ways: the fast adapter (``sim.env``) starts an action and jumps straight
to its end; the emulated CAN boards start the same actions and advance the same world by
a clock. Between breakpoints everything is linear, so ``advance`` steps from breakpoint to
breakpoint and the metrics it integrates are exact.

Action timeline: collateral transitions happen as the action starts (the robot leaves the
dock the moment it moves); during ``duration_s`` its ``level_rates`` override the state
rates; then its own result is applied (the first branch whose condition holds); then, if
it has an ``until``, it keeps running until the level reaches the target. It succeeds if
``succeeds_if`` holds at the end of its timed part; a level reaching its minimum while the
depletion's ``unless`` does not hold fails it, applies the rescue and holds the robot
inactive for ``inactive_s``. Drive effects are applied on success only.

A world that is not exact (docs/results.md) renders its imperfections from its own seed,
in one place for both paths: an action's run draws its variation when it begins (a stream of
its own per action, so a wait the boards never run does not shift another's draws); a level
with a ``reading`` is read through a gauge (``sim.readings``), by the fast adapter and the
emulated battery board alike, and an ``until`` on it ends at the first sample that reads the
target, as the robot's skill does; a fading level counts its cycles; a drift swaps the
world's numbers at its hour. The world keeps the truth; the robot is handed readings.
"""

from __future__ import annotations

import math

import numpy as np

from maggie_hw.decision.drives import Drives
from maggie_hw.decision.observation import Observation
from maggie_hw.decision.wellbeing import Wellbeing
from maggie_hw.errors import InfeasibleActionError
from maggie_hw.scenario.model import Scenario, Transition, until_patience_s
from maggie_hw.sim import activity as draw
from maggie_hw.sim.activity import FAILED_BY_ITSELF, ActionResult, Activity, Inactivity, WorldEvent
from maggie_hw.sim.gauge import Gauge
from maggie_hw.sim.readings import LevelReadings
from maggie_hw.vocabulary import CANCELED, FAILED, SUCCEEDED, PhaseMetrics

EPS = 1e-9
INF = math.inf
MAX_PIECES = 1_000_000         # breakpoints in one advance before the world gives up


class World:
    """One seeded run of ``scenario`` in continuous time: ``begin`` an action, ``advance`` or ``run`` it."""

    def __init__(self, scenario: Scenario, rng: np.random.Generator | None = None) -> None:
        self.scenario = scenario
        self.wellbeing = Wellbeing.of(scenario)
        self.drives = Drives(scenario)
        self.reset(rng or np.random.default_rng())

    # -- state ---------------------------------------------------------------------------
    def reset(self, rng: np.random.Generator) -> None:
        s = self.scenario
        self.rng = rng
        self.t = 0.0
        self.numbers = s                     # the world's numbers now (a drift swaps them)
        self._levels = s.levels
        self._events = s.events
        self._drift = list(s.drift)
        self.states: list[int] = [o.initial for o in s.objects]
        self.levels: list[float] = [lv.initial for lv in s.levels]
        self.drives.reset()
        self.level_rate_fault: dict[int, float] = {}   # injected: level -> forced rate
        self.event_due: list[float] = [INF] * len(s.events)
        self.activity: Activity | Inactivity | None = None
        self.metrics = PhaseMetrics()
        self.log: list[WorldEvent] = []      # what happened since the current action began
        self.moves: list[tuple[int, int, float]] = []   # ... and each object state it changed
        self.capacity = [1.0] * len(s.levels)      # what is left of each fading level's capacity
        self.cycles = [0] * len(s.levels)          # times each level was refilled to its maximum
        self.gauges: dict[int, Gauge] = {}
        self._action_rngs: list[np.random.Generator] = []
        if s.imperfect:                      # its own streams: an exact world draws nothing more
            own = rng.spawn(1)[0]
            key = int(own.integers(2 ** 63))
            self.gauges = {i: Gauge(lv.reading, lv, key + i) for i, lv in enumerate(s.levels)
                           if lv.reading is not None}
            self._action_rngs = own.spawn(len(s.actions))
        self.readings = LevelReadings(self.gauges)
        self._fading = any(lv.fade_per_cycle > 0 for numbers in [s, *(d.numbers for d in s.drift)]
                           for lv in numbers.levels)
        self._schedule_events()

    def drive_values(self) -> tuple[float, ...]:
        return self.drives.values(self.levels)

    def wellbeing_now(self) -> float:
        return self.wellbeing.value(self.drive_values())

    def observation(self) -> Observation:
        """What the robot perceives now: the states, and each level as its board reads it
        (the drives sensed from those readings)."""
        if not self.gauges:
            return Observation(tuple(self.states), self.drive_values(), self.t, tuple(self.levels))
        read = self.read_levels()
        return Observation(tuple(self.states), self.drives.values(read), self.t, read)

    # -- what the boards read ------------------------------------------------------------
    def latest_reading(self, level: int) -> tuple[int, float]:
        """(sample number, reading) of the last sample of ``level``'s gauge taken by now."""
        return self.readings.latest(level, self.t, self._levels, self.levels)

    def readings_between(self, a: float, b: float) -> list[tuple[int, float, float]]:
        """(level, time, reading) of every gauge sample in (a, b], and the last one taken by
        ``a``: what the robot read while an action ran from ``a`` to ``b``, in time order."""
        return self.readings.between(a, b, self._levels, self.levels)

    def read_levels(self) -> tuple[float, ...]:
        """Every level as the robot reads it now: a gauge's latest sample, else the truth."""
        return tuple(self.latest_reading(i)[1] if i in self.gauges else x
                     for i, x in enumerate(self.levels))

    def _read(self, level: int) -> float:
        """The level as the robot reads it (what an ``until`` on it waits for)."""
        return self.latest_reading(level)[1] if level in self.gauges else self.levels[level]

    @property
    def inactive(self) -> bool:
        """Carried to the dock after a depletion, sitting out its inactive time."""
        act = self.activity
        return act is not None and act.stage == "inactive"

    def take_metrics(self) -> PhaseMetrics:
        """The metrics since the last call, and a fresh accumulator from now on."""
        m, self.metrics = self.metrics, PhaseMetrics()
        return m

    # -- actions -------------------------------------------------------------------------
    def begin(self, action: int) -> Activity:
        """Start ``action``: check it is feasible, apply its collateral transitions."""
        busy = self.activity
        if isinstance(busy, Activity):
            raise InfeasibleActionError(f"{busy.action.name!r} is still running")
        if busy is not None:
            raise InfeasibleActionError("the robot is inactive after a depletion")
        spec = self.numbers.actions[action]
        if self.states[spec.obj] not in spec.from_states:
            obj = self.scenario.objects[spec.obj]
            raise InfeasibleActionError(
                f"action {spec.name!r} is not feasible with {obj.name} {obj.states[self.states[spec.obj]]!r}")
        self.activity = draw.begun(spec, self.t, self._action_rngs[action] if spec.variation.any else None)
        if spec.until is not None:          # as the robot's skill gives up on it
            self.activity.deadline_s = self.t + until_patience_s(
                spec, self.scenario.levels[spec.until.level], self._read(spec.until.level))
        self.log = []
        self.moves = []
        self.readings.keep_from_now(self.t)
        if self.activity.fails:              # nothing of it happens: only its time and rates
            self._schedule_events()
        else:
            self._apply(spec.collateral)
        return self.activity

    def cancel(self, reason: str) -> None:
        """Stop the running action now (operator cancel, e-stop): no result, no effects."""
        act = self.activity
        if isinstance(act, Activity) and act.stage in ("timed", "until"):
            self._finish(act, CANCELED, reason)

    def run(self, action: int) -> ActionResult:
        """Fast adapter: run ``action`` to its end in one jump of simulated time."""
        self.begin(action)
        self.advance(INF)
        act = self.take_finished()
        assert act is not None and act.status is not None
        return ActionResult(action, act.status, act.reason, act.started_s, act.ended_s,
                            list(self.log), list(self.moves))

    @property
    def finished(self) -> bool:
        return self.activity is not None and self.activity.stage == "done"

    def take_finished(self) -> Activity | Inactivity | None:
        """The finished activity, if any, clearing the slot for the next action."""
        if self.finished:
            act, self.activity = self.activity, None
            return act
        return None

    # -- time ----------------------------------------------------------------------------
    def advance(self, until_s: float) -> None:
        """Advance to ``until_s`` piece by piece; stops early when the running action ends."""
        start, pieces = self.t, 0
        while not self.finished:
            if until_s == INF:
                if self.activity is None:
                    raise InfeasibleActionError("advancing forever with nothing running")
            elif self.t >= until_s - EPS:
                return
            self._piece(until_s)
            pieces += 1
            if pieces > MAX_PIECES:
                raise InfeasibleActionError(
                    f"the world took {MAX_PIECES:,} steps in {self.t - start:.3g} robot-s: its "
                    "events come too fast to simulate (see the scenario's [[events]] mean_s)")

    def level_rates(self) -> list[float]:
        act = self.activity
        timed = isinstance(act, Activity) and act.stage == "timed"
        override = act.action.level_rates if timed else ()   # type: ignore[union-attr]
        rates = []
        for i, lv in enumerate(self._levels):
            rate = lv.default_rate_per_s
            for rule in lv.rates:
                if rule.when.holds(self.states):
                    rate = rule.rate_per_s
                    break
            for li, r in override:
                if li == i:
                    rate = r * act.rate_factor               # type: ignore[union-attr]
            if i in self.level_rate_fault and rate > 0:
                rate = self.level_rate_fault[i]
            if rate < 0 and self.capacity[i] != 1.0:
                rate /= self.capacity[i]                 # a faded battery drains faster
            rates.append(rate)
        return rates

    def horizon(self, until_s: float = INF) -> float:
        """Time from now to the next breakpoint (at most ``until_s - t``): the end of a
        timed or inactive stage, an event, a level reaching a bound, a target or a kink of a
        sensed drive, a growing drive saturating or its satisfaction time ending. ``inf``
        when nothing will ever happen."""
        return self._horizon(until_s)[0]

    def _horizon(self, until_s: float) -> tuple[float, bool, list[float], list[float]]:
        """(horizon, stuck, level rates, drive growth rates) of the piece starting now;
        ``stuck`` when the running action waits for a level target that no rate moves
        towards and nothing else is due either (then it can only fail)."""
        t = self.t
        h = until_s - t
        act = self.activity
        if act is not None and act.stage in ("timed", "inactive"):
            h = min(h, act.stage_end_s - t)
        if isinstance(act, Activity) and act.stage == "until":
            h = min(h, act.deadline_s - t)
        for due in self.event_due:
            h = min(h, due - t)
        rates = self.level_rates()
        levels = self.levels
        for i, lv in enumerate(self._levels):
            r = rates[i]
            if r < 0 and levels[i] > lv.minimum:
                h = min(h, (levels[i] - lv.minimum) / -r)
            elif r > 0 and levels[i] < lv.maximum:
                h = min(h, (lv.maximum - levels[i]) / r)
        if self._drift:
            h = min(h, self._drift[0].at_s - t)
        if isinstance(act, Activity) and act.stage == "until" and act.action.until is not None:
            tgt = act.action.until
            r = rates[tgt.level]
            if tgt.level in self.gauges:
                due = self.readings.first_at_least(tgt.level, tgt.at_least, r, h, self.t,
                                                   self.levels[tgt.level], self._levels[tgt.level])
                if due == INF and h == INF:
                    return h, True, rates, []
                h = min(h, due)
            elif r > 0:
                h = min(h, (tgt.at_least - levels[tgt.level]) / r)
            elif h == INF:
                return h, True, rates, []
        for i, kinks in self.drives.kinks.items():
            r = rates[i]
            for k in kinks:
                if (r < 0 and levels[i] > k + EPS) or (r > 0 and levels[i] < k - EPS):
                    h = min(h, (k - levels[i]) / r)
        growth = self.drives.growth_rates(t)
        return min(h, self.drives.next_change(t, growth)), False, rates, growth

    def _piece(self, until_s: float) -> None:
        """One linear piece: find the next breakpoint, integrate up to it, handle it."""
        h, stuck, rates, growth = self._horizon(until_s)
        act = self.activity
        if stuck and isinstance(act, Activity) and act.action.until is not None:
            tgt = act.action.until
            self._finish(act, FAILED, f"{self._levels[tgt.level].name} cannot reach {tgt.at_least:g}")
            return
        if h == INF:
            raise InfeasibleActionError("the world cannot advance: nothing will ever happen")
        h = max(h, 0.0)
        t = self.t
        levels = self.levels
        w0 = self.wellbeing_now()
        if self.gauges:
            self.readings.remember(t, levels, rates)
        before = list(levels) if self._fading else levels
        for i, lv in enumerate(self._levels):
            levels[i] = min(max(levels[i] + rates[i] * h, lv.minimum), lv.maximum)
        if self._fading:
            for i, lv in enumerate(self._levels):
                if lv.fade_per_cycle > 0 and rates[i] > 0 and before[i] < lv.maximum <= levels[i]:
                    self.cycles[i] += 1                  # refilled: one more cycle
                    self.capacity[i] *= 1.0 - lv.fade_per_cycle
        self.drives.grow(growth, h)
        self.t = t + h
        self.metrics.add_piece(w0, self.wellbeing_now(), h, self.wellbeing.secure)
        self._breakpoint()

    def _breakpoint(self) -> None:
        """Handle whatever happens at the current time."""
        t = self.t
        while self._drift and t >= self._drift[0].at_s - EPS:
            self._retune(self._drift.pop(0).numbers)
        for i, due in enumerate(self.event_due):
            if due <= t + EPS:
                ev = self._events[i]
                self.event_due[i] = INF
                self.log.append(WorldEvent(t, ev.name))
                self._apply(ev.transitions)
        for i, lv in enumerate(self._levels):
            dep = lv.depletion
            if (dep is not None and self.levels[i] <= lv.minimum + EPS
                    and not dep.unless.holds(self.states)
                    and not (self.activity is not None and self.activity.stage == "inactive")):
                self._deplete(lv.name, dep.inactive_s)
                self._apply(dep.transitions)
        act = self.activity
        if act is None or act.stage == "done":
            return
        if act.stage == "inactive":
            if t >= act.stage_end_s - EPS:
                act.stage, act.ended_s = "done", t
            return
        assert isinstance(act, Activity)                # an Inactivity is only ever inactive
        spec = act.action
        if act.stage == "timed" and t >= act.stage_end_s - EPS:
            if act.fails:
                self._finish(act, FAILED, FAILED_BY_ITSELF)
                return
            act.success_pending = spec.succeeds_if.holds(self.states)
            for branch in spec.outcomes:
                if branch.when.holds(self.states):
                    if self.states[spec.obj] != branch.state:
                        self.moves.append((spec.obj, branch.state, t))
                    self.states[spec.obj] = branch.state
                    break
            self._schedule_events()
            if spec.until is None:
                self._complete(act)
                return
            act.stage = "until"
        until = spec.until
        if act.stage == "until" and until is not None and self._read(until.level) >= until.at_least - EPS:
            self._complete(act)
        elif act.stage == "until" and t >= act.deadline_s - EPS:
            self._finish(act, FAILED, "deadline passed")

    def _retune(self, numbers: Scenario) -> None:
        """A drift: from now on the world's numbers are ``numbers``' (a running action keeps
        its own; a CD already playing ends when it was due)."""
        self.numbers = numbers
        self._levels = numbers.levels
        self._events = numbers.events

    def _deplete(self, level: str, inactive_s: float) -> None:
        """A level ran out: the running action fails and the robot is inactive for a while."""
        t = self.t
        self.metrics.depletions += 1
        self.log.append(WorldEvent(t, "depletion", level))
        act = self.activity
        if act is None:
            self.activity = Inactivity(t, t + inactive_s, f"{level} depleted")
            return
        act.status, act.reason = FAILED, f"{level} depleted"
        act.stage, act.stage_end_s = "inactive", t + inactive_s

    def _complete(self, act: Activity) -> None:
        if act.success_pending:
            for d in act.action.satisfies:
                self.drives.satisfy(d, self.t)
            self._finish(act, SUCCEEDED, "")
        else:
            self._finish(act, FAILED, "success condition did not hold at the end")

    def _finish(self, act: Activity, status: str, reason: str) -> None:
        act.status, act.reason, act.ended_s, act.stage = status, reason, self.t, "done"

    def _apply(self, transitions: tuple[Transition, ...]) -> None:
        for tr in transitions:
            was = self.states[tr.obj]
            tr.apply(self.states)
            if self.states[tr.obj] != was:
                self.moves.append((tr.obj, self.states[tr.obj], self.t))
        self._schedule_events()

    def _schedule_events(self) -> None:
        """Memoryless events: draw a due time when the condition starts holding, drop it when not."""
        for i, ev in enumerate(self._events):
            if ev.while_.holds(self.states):
                if self.event_due[i] == INF:
                    self.event_due[i] = self.t + float(self.rng.exponential(ev.mean_s))
            else:
                self.event_due[i] = INF
