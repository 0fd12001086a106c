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
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from maggie_hw.decision.drives import Drives
from maggie_hw.decision.observation import Observation
from maggie_hw.decision.wellbeing import Wellbeing
from maggie_hw.errors import InfeasibleActionError
from maggie_hw.loop.metrics import PhaseMetrics
from maggie_hw.loop.outcomes import CANCELED, FAILED, SUCCEEDED
from maggie_hw.scenario.model import ActionSpec, Scenario, Transition

EPS = 1e-9
INF = math.inf
MAX_PIECES = 1_000_000         # breakpoints in one advance before the world gives up


@dataclass
class Activity:
    """An action the world is running for the robot, and where it is in its timeline.

    ``stage`` runs "timed" -> ("until") -> "done", or to "inactive" -> "done" on depletion.
    """

    action: ActionSpec
    started_s: float
    stage: str
    stage_end_s: float              # end of the "timed" or "inactive" stage
    status: str | None = None       # succeeded / failed / canceled, once known
    reason: str = ""
    success_pending: bool = True    # succeeds_if held at the end of the timed part
    ended_s: float = INF


@dataclass
class Inactivity:
    """The robot carried to the dock after a depletion between actions: nothing can start
    before ``stage_end_s``. ``stage`` runs "inactive" -> "done"."""

    started_s: float
    stage_end_s: float
    reason: str
    stage: str = "inactive"
    status: str = FAILED
    ended_s: float = INF


@dataclass
class WorldEvent:
    time_s: float
    name: str
    detail: str = ""


@dataclass
class ActionResult:
    action: int
    status: str
    reason: str
    started_s: float
    ended_s: float
    events: list[WorldEvent] = field(default_factory=list)


class World:
    def __init__(self, scenario: Scenario, rng: np.random.Generator | None = None) -> None:
        self.scenario = scenario
        self.wellbeing = Wellbeing.of(scenario)
        self.drives = Drives(scenario)
        self._levels = scenario.levels
        self._events = scenario.events
        self.reset(rng or np.random.default_rng())

    # -- state ---------------------------------------------------------------------------
    def reset(self, rng: np.random.Generator) -> None:
        s = self.scenario
        self.rng = rng
        self.t = 0.0
        self.states: list[int] = [o.initial for o in s.objects]
        self.levels: list[float] = [lv.initial for lv in s.levels]
        self.drives.reset()
        self.level_rate_fault: dict[int, float] = {}   # injected: level -> forced rate
        self.event_due: list[float] = [INF] * len(s.events)
        self.activity: Activity | Inactivity | None = None
        self.metrics = PhaseMetrics()
        self.log: list[WorldEvent] = []      # what happened since the current action began
        self._schedule_events()

    def drive_values(self) -> tuple[float, ...]:
        return self.drives.values(self.levels)

    def wellbeing_now(self) -> float:
        return self.wellbeing.value(self.drive_values())

    def observation(self) -> Observation:
        return Observation(tuple(self.states), self.drive_values(), self.t, tuple(self.levels))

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
        spec = self.scenario.actions[action]
        if self.states[spec.obj] not in spec.from_states:
            obj = self.scenario.objects[spec.obj]
            raise InfeasibleActionError(
                f"action {spec.name!r} is not feasible with {obj.name} {obj.states[self.states[spec.obj]]!r}")
        self.activity = Activity(spec, self.t, "timed", self.t + spec.duration_s)
        self.log = []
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
                            list(self.log))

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
        override = act.action.level_rates if isinstance(act, Activity) and act.stage == "timed" else ()
        rates = []
        for i, lv in enumerate(self._levels):
            rate = lv.default_rate_per_s
            for rule in lv.rates:
                if rule.when.holds(self.states):
                    rate = rule.rate_per_s
                    break
            for li, r in override:
                if li == i:
                    rate = r
            if i in self.level_rate_fault and rate > 0:
                rate = self.level_rate_fault[i]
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
        if isinstance(act, Activity) and act.stage == "until" and act.action.until is not None:
            tgt = act.action.until
            r = rates[tgt.level]
            if r > 0:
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
        for i, lv in enumerate(self._levels):
            levels[i] = min(max(levels[i] + rates[i] * h, lv.minimum), lv.maximum)
        self.drives.grow(growth, h)
        self.t = t + h
        self.metrics.add_piece(w0, self.wellbeing_now(), h, self.wellbeing.secure)
        self._breakpoint()

    def _breakpoint(self) -> None:
        """Handle whatever happens at the current time."""
        t = self.t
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
            act.success_pending = spec.succeeds_if.holds(self.states)
            for branch in spec.outcomes:
                if branch.when.holds(self.states):
                    self.states[spec.obj] = branch.state
                    break
            self._schedule_events()
            if spec.until is None:
                self._complete(act)
                return
            act.stage = "until"
        until = spec.until
        if act.stage == "until" and until is not None and self.levels[until.level] >= until.at_least - EPS:
            self._complete(act)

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
            tr.apply(self.states)
        self._schedule_events()

    def _schedule_events(self) -> None:
        """Memoryless events: draw a due time when the condition starts holding, drop it when not."""
        for i, ev in enumerate(self._events):
            if ev.while_.holds(self.states):
                if self.event_due[i] == INF:
                    self.event_due[i] = self.t + float(self.rng.exponential(ev.mean_s))
            else:
                self.event_due[i] = INF
