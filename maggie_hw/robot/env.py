"""The robot adapter: the decision loop's environment, made of drivers, machines and skills.

It fits ``loop.Environment`` (``reset``, ``step``, ``time_s``, ``take_metrics``), so the same
protocol runner and the same service loop drive the real robot or emulated boards. One
thread — the caller's — owns the object machines and the skill lifecycle; the drivers'
listener callbacks only enqueue events, which ``pump`` consumes.

The robot's drives live here (they are the robot's, not the world's): growing drives move
with the clock, a sensed drive follows the level its board reports, and the wellbeing
metrics are integrated along the way.

A battery depletion is handled whenever it is seen — during a skill (the skill fails),
between skills, while paused or e-stopped: it is counted at once, reported by the next
step's ``info["depleted"]``, and no skill starts until the scenario's inactive time has
passed (a step asked for earlier waits it out and is rejected; ``robot.depletion``).

Each step's ``info`` carries what the experience of it needs: ``start``, the observation
when the skill began (on a time-scaled clock the robot's own decision and writes take robot
time, so it is later than the one decided on), and ``readings``, every new sample of the
gauge received while it ran, with the last one before it.
"""

from __future__ import annotations

import math
import queue
import threading
from collections import deque
from collections.abc import Callable
from typing import Any

from maggie_hw.clock import Clock
from maggie_hw.decision.drives import Drives
from maggie_hw.decision.observation import Observation
from maggie_hw.decision.wellbeing import Wellbeing
from maggie_hw.drivers.events import READY, RESET, BatteryStatus, BoardHealth, BusFault, Event, Wakeup
from maggie_hw.errors import HardwareUnavailable, MaggieError
from maggie_hw.fsm.objects import ObjectMachines
from maggie_hw.fsm.skill import SkillRun
from maggie_hw.robot.board_drivers import RobotDrivers
from maggie_hw.robot.depletion import DepletionWatch
from maggie_hw.robot.perception import BoardPerception
from maggie_hw.robot.skills import Skill, make_skill
from maggie_hw.robot.surprises import Surprise, Surprises
from maggie_hw.robot.timing import Lag, Pace
from maggie_hw.scenario.model import ActionSpec, Scenario
from maggie_hw.vocabulary import CANCELED, FAILED, INFRASTRUCTURE, REJECTED, SUCCEEDED, PhaseMetrics
from maggie_hw.wiring import Wiring

POLL_WALL_S = 0.02           # longest wall time between two looks at the queue
SUPERVISION_SLACK_S = 1e-6   # bus time past a deadline at which to look again
INACTIVE = "inactive after a battery depletion"


class BoardsNotReady(HardwareUnavailable):
    """The boards did not all send operational heartbeats in time."""


class ResetCancelled(MaggieError):
    """``request_cancel`` came while ``reset`` was waiting for the boards (e.g. SIGTERM)."""


class RobotEnv:
    """The robot as the decision loop's environment: ``reset`` waits for its boards, ``step``
    runs one skill on them and says what came of it, in robot time. A newcomer looks first at
    ``machines`` (the object states as perceived), ``drives`` and ``metrics`` (grown with its
    clock), ``health`` (each board's), ``estop`` (the latch every door sets), ``surprises``
    (moves the scenario says cannot happen) and ``lag``/``pace`` (skills' time against its)."""

    def __init__(self, scenario: Scenario, drivers: RobotDrivers, clock: Clock) -> None:
        self.scenario = scenario
        self.drivers = drivers
        self.clock = clock
        self.wiring = Wiring(scenario)             # a world without [wiring] is refused here
        self.machines = ObjectMachines(scenario)
        self.perception = BoardPerception(self.wiring, self.machines)
        self.drives = Drives(scenario)
        self.wellbeing = Wellbeing.of(scenario)
        self.metrics = PhaseMetrics()
        self.health = {name: board.health for name, board in drivers.boards.items()}
        self.faults: deque[BusFault] = deque(maxlen=100)      # the latest bus faults
        self._t0 = clock.now()
        self._origin = 0.0                       # robot time at _t0: where the last life ended
        self.started = False                     # robot time has begun (reset: the boards ready)
        self._t_drives = 0.0
        self._lost: set[str] = set()
        self.board_news: deque[BoardHealth] = deque(maxlen=64)   # changes not yet told (service)
        battery = self.wiring.battery
        self.depletion = DepletionWatch(None if battery is None else scenario.levels[battery].depletion)
        self.current: SkillRun | None = None
        self.current_skill: Skill | None = None
        self.estop = threading.Event()          # latched until released
        self._cancel_reason: str | None = None
        self.on_pump: Callable[[], None] | None = None   # e.g. the systemd watchdog ping
        self._longest = clock.longest_wait(POLL_WALL_S)
        self.lag = Lag()
        self.pace = Pace()
        self._reset_seen: set[str] = set()     # boards that restarted during the running skill
        self._sample: tuple[int, float, float] | None = None    # last (counter, clock time, reading)
        self.surprises = Surprises(scenario)    # moves the scenario says the world cannot make
        self._surprised: list[Surprise] = []    # ... since the last step ended
        self._moves: list[tuple[int, int, float]] = []  # the object states seen to change since then
        self._last_action: int | None = None
        self._satisfied_now: tuple[int, ...] = ()     # a success's drives, satisfied as it ends
        self._readings: list[tuple[int, float, float]] | None = None   # during a skill: what it read

    # -- the environment interface --------------------------------------------------------
    @property
    def time_s(self) -> float:
        """Robot time: from ``reset``'s ``start_s`` (the service's robot lives on from where
        its last life ended), in the clock's seconds; standing still at it until the robot's
        time begins (the boards ready)."""
        return self._origin + (self.clock.now() - self._t0 if self.started else 0.0)

    def resume_at(self, start_s: float) -> None:
        """Where robot time stands while the robot waits for its boards (``reset`` begins it
        there): a service's, where its last life ended."""
        if not self.started:
            self._origin = self._t_drives = start_s

    def _robot_time(self, clock_t: float) -> float:
        return self._origin + clock_t - self._t0

    def robot_time_at(self, clock_t: float) -> float | None:
        """Robot time at the clock's time ``clock_t`` (any thread); None before ``reset`` has
        begun robot time: it begins when the boards are ready."""
        return self._robot_time(clock_t) if self.started else None

    def reset(self, seed: Any = None, timeout_s: float = 5.0,
              start_s: float = 0.0) -> tuple[Observation, dict[str, Any]]:
        """Wait for every board to be ready and for their first status; start the drives at 0
        and robot time at ``start_s`` (a service resuming its state: where its last life ended).

        ``seed`` is accepted for the interface's sake: the robot's world is not seeded.
        ``timeout_s`` is bus (wall) time; ``request_cancel`` (from any thread) ends the wait
        at once with ResetCancelled."""
        self.drivers.pc.start_beating()
        deadline = self.clock.bus_now() + timeout_s
        while not (all(h == READY for h in self.health.values())
                   and self.drivers.battery.status is not None and self.drivers.base.status is not None
                   and self.drivers.ir.sound_db is not None):
            if self._cancel_reason is not None:
                raise ResetCancelled(f"stopped while waiting for the boards ({self._cancel_reason})")
            if self.clock.bus_now() > deadline:
                boards = ", ".join(f"{b} {h}" for b, h in self.health.items())
                raise BoardsNotReady(f"boards not ready after {timeout_s:.1f} s: {boards}")
            self.pump(self.clock.scale * POLL_WALL_S)
        self._origin = self._t_drives = start_s
        self._t0 = self.clock.now()
        self.started = True
        self.drives.reset()
        self.metrics = PhaseMetrics()
        self.depletion.reset()
        return self.observation(), {}

    def observation(self) -> Observation:
        """What the robot perceives now: its drives advanced to the very time it is stamped
        with (one look at the clock: a scaled one moves between two)."""
        return self._observe(self._advance_drives())

    def _observe(self, t: float) -> Observation:
        """The observation at ``t``, the time the drives were just advanced to."""
        levels = self.perception.levels()
        return Observation(self.machines.state_vector(), self.drives.values(levels), t, tuple(levels))

    def take_metrics(self) -> PhaseMetrics:
        self._advance_drives()
        m, self.metrics = self.metrics, PhaseMetrics()
        return m

    def step(self, action: int) -> tuple[Observation, float, bool, bool, dict[str, Any]]:
        spec = self.scenario.actions[action]
        # the skill's span, its drives' change and its metrics all begin at one instant: a
        # scaled clock's time between two looks would make a short skill's growth look faster
        before = self.observation()
        started, mark = before.time_s, self.metrics.mark()
        battery = self.wiring.battery
        self._readings = [] if self._sample is None or battery is None else \
            [(battery, self._robot_time(self._sample[1]), self._sample[2])]
        run = SkillRun(spec.name, on_success=lambda: self._satisfy_at_end(spec.satisfies))
        self.current = run
        if self.time_s < self.depletion.until:
            self._sit_out()                             # carried to the dock: inactive
            run.refuse(reason=INACTIVE)
            return self._end(run, spec, before, started, mark)
        if before.states[spec.obj] not in spec.from_states:
            run.refuse(reason=f"{spec.name} is not feasible in {self.machines.state_names()}")
            return self._end(run, spec, before, started, mark)
        self._cancel_reason = None
        if self.estop.is_set():
            run.cancel(reason="e-stop engaged")
            return self._end(run, spec, before, started, mark)
        skill = make_skill(self.wiring.skills[action], spec, self.drivers, self.perception)
        self.current_skill = skill
        self.depletion.in_skill = False
        self._reset_seen.clear()
        run.launch()
        failure = skill.begin(self.clock.now())
        infrastructure = False                         # the robot's own failure, not the world's
        if failure:
            run.fail(reason=failure)
            infrastructure = True
        while not run.done:
            now = self.clock.now()
            verdict = self._verdict(skill, now)
            if verdict is None:
                self.pump(min(self._next_look(skill, now) - now, self._longest), skill)
                continue
            how, reason, infrastructure = verdict
            if how == CANCELED:
                run.cancel(reason=reason)
                self.drivers.base.halt()
            elif how == SUCCEEDED:
                run.reach_goal()
            else:
                run.fail(reason=reason)
        self.current_skill = None
        if run.state == FAILED and "BASE" in skill.boards:
            self.drivers.base.halt()                    # a failed skill leaves the base still
        self._sit_out()                                 # depleted during the skill: inactive
        return self._end(run, spec, before, started, mark, infrastructure, bool(skill.boards))

    def _verdict(self, skill: Skill, now: float) -> tuple[str, str, bool] | None:
        """What ends the running skill now, most pressing first, if anything does: (how —
        CANCELED, FAILED or SUCCEEDED —, why, whether it is the robot's own failure rather
        than the world's)."""
        if self._cancel_reason is not None or self.estop.is_set():
            return CANCELED, self._cancel_reason or "e-stop", False
        if self.depletion.in_skill:
            return FAILED, "battery depleted", False
        if lost := self._lost.intersection(skill.boards):
            return FAILED, "board " + ", ".join(f"{b} {self.health[b]}" for b in sorted(lost)), True
        if reset := self._reset_seen.intersection(skill.boards):
            return FAILED, "board " + ", ".join(f"{b} {RESET}" for b in sorted(reset)), True
        if skill.ack_overdue():
            return FAILED, "no acknowledgement", True
        if (out := skill.outcome(now)) is not None:
            status, reason = out
            return status, reason, status != SUCCEEDED and skill.infrastructure
        if now > skill.deadline():
            return FAILED, "deadline passed", False
        return None

    def _next_look(self, skill: Skill, now: float) -> float:
        """The next moment the running skill's outcome can change without an event. A due
        time already past (a skill whose time is up but whose effect is not yet seen) waits
        for an event or the deadline instead: on a manual clock it would never move."""
        return min(t for t in (skill.next_due(), skill.deadline() + 1e-9, self._robot_at(skill.ack_due()),
                               self._robot_at(self._supervision_due())) if t > now)

    def request_cancel(self, reason: str) -> None:
        """Ask the running skill to cancel (any thread): no effects, the base halted."""
        self._cancel_reason = reason
        self.drivers.events.put(Wakeup(reason))          # the loop looks at once

    def engage_estop(self) -> None:
        """E-stop (any thread): halt the base at once, latch until released; the running skill
        is canceled (``step`` sees the latch), and a wait for the boards goes on, held."""
        self.estop.set()
        self.drivers.base.halt()
        self.drivers.events.put(Wakeup("e-stop"))         # the loop looks at once

    def release_estop(self) -> None:
        self.estop.clear()

    def close(self) -> None:
        self.drivers.pc.stop_beating()

    # -- internals ------------------------------------------------------------------------
    def _end(self, run: SkillRun, spec: ActionSpec, before: Observation, started: float,
             mark: PhaseMetrics, infrastructure: bool = False, on_boards: bool = False
             ) -> tuple[Observation, float, bool, bool, dict[str, Any]]:
        # the drive effects of a success at the very instant the step ends: what the robot's
        # experience says of a satisfaction (when it began) is then exactly when it did
        t = self._advance_drives()
        for d in self._satisfied_now:
            self.drives.satisfy(d, t)
        self._satisfied_now = ()
        after = self._observe(t)
        if spec.until is None and spec.duration_s > 0 and run.state in (SUCCEEDED, FAILED):
            took = after.time_s - started
            if on_boards:                   # a wait is the robot's own timer: it tells nothing
                self.pace.add(spec.duration_s, took, run.state == SUCCEEDED, run.reason == "deadline passed")
            if run.state == SUCCEEDED:
                self.lag.add(took - spec.duration_s, spec.duration_s)
        # a rejected skill did nothing: no reward, as in the simulator
        reward = 0.0 if run.state == REJECTED else self.wellbeing.reward(before.drives, after.drives)
        self.current = None
        surprised, moves = self._take_seen()
        self.surprises.lived(before.states, None if run.state == REJECTED else spec.index, started,
                             after.time_s, moves, after.states)
        info = {"status": run.state, "reason": run.reason, "started_s": started,
                "ended_s": after.time_s, "effects_applied": run.effects_applied,
                "readings": tuple(self._readings or ()), INFRASTRUCTURE: infrastructure, "start": before,
                "unexpected": surprised, "moves": moves,
                **self.metrics.since(mark)}
        self._readings = None
        self._last_action = spec.index
        if self.depletion.take_unreported():
            info["depleted"] = True
        return after, reward, False, False, info

    def _take_seen(self) -> tuple[list[list[str]], tuple[tuple[int, int, float], ...]]:
        """What was seen since the last step ended (the step's own, and any between the two):
        the surprises as the decision log keeps them, [object, from, to, during], and each
        change of the object states at the robot time it was seen, (object, state, time)."""
        surprised = [[s.object, s.from_state, s.to_state, s.during] for s in self._surprised]
        moves, self._surprised, self._moves = tuple(self._moves), [], []
        return surprised, moves

    def wait(self, robot_s: float) -> None:
        """Let ``robot_s`` of robot time pass, handling every event on the way (no skill)."""
        end = self.time_s + robot_s
        while self.time_s < end:
            self.pump(min(end - self.time_s, self._longest))

    def _sit_out(self) -> None:
        """Wait until the inactive time after a depletion has passed (a rescue seen while
        waiting moves its end)."""
        while self.time_s < self.depletion.until:
            self.pump(min(self.depletion.until - self.time_s, self._longest))

    def _robot_at(self, bus_t: float) -> float:
        """The robot time at which bus time reaches ``bus_t`` (inf for inf)."""
        if bus_t == math.inf:
            return math.inf
        return self.clock.now() + (bus_t - self.clock.bus_now() + SUPERVISION_SLACK_S) * self.clock.scale

    def _supervision_due(self) -> float:
        return min((b.lost_due() for b in self.drivers.boards.values()), default=math.inf)

    def _satisfy_at_end(self, drives: tuple[int, ...]) -> None:
        """The skill succeeded: its drives are satisfied as the step ends (``_end``)."""
        self._satisfied_now = drives

    def _advance_drives(self) -> float:
        """The drives and the metrics grown to now; the robot time they are at."""
        t = self.time_s
        if t > self._t_drives:
            secure = self.wellbeing.secure
            value = self.wellbeing.value
            self.drives.advance(self._t_drives, t, self.perception.levels(),
                                lambda d0, d1, h: self.metrics.add_piece(value(d0), value(d1), h, secure))
            self._t_drives = t
        return self._t_drives

    def pump(self, robot_timeout: float, skill: Skill | None = None) -> None:
        """Wait for one event (at most ``robot_timeout``), then handle everything queued."""
        ev = self.clock.get(self.drivers.events, robot_timeout)
        self.drivers.poll()
        if self.on_pump is not None:
            self.on_pump()
        while ev is not None:
            self._handle(ev, skill)
            try:
                ev = self.drivers.events.get_nowait()
            except queue.Empty:
                ev = None

    def _handle(self, ev: Event, skill: Skill | None) -> None:
        # Drives grow up to the moment the world changed, then with the new battery level.
        self._advance_drives()
        if isinstance(ev, BoardHealth):
            self.health[ev.board] = ev.state
            self.board_news.append(ev)
            if ev.state == RESET:
                self._reset_seen.add(ev.board)       # what it was doing is gone, even once ready
            if ev.state == READY:
                self._lost.discard(ev.board)
            else:
                self._lost.add(ev.board)
            return
        if isinstance(ev, BusFault):
            self.faults.append(ev)
            return
        if isinstance(ev, Wakeup):
            return
        before = self.machines.state_vector()
        if self.perception.on_event(ev):
            self._on_depletion()
        after = self.machines.state_vector()
        if after != before and self.started:
            t = self.time_s
            running = self.current_skill.spec.index if self.current_skill is not None else None
            self._surprised += self.surprises.check(before, after, running, self._last_action, t)
            self._moves += [(obj, b, t) for obj, (a, b) in enumerate(zip(before, after)) if a != b]
        if isinstance(ev, BatteryStatus) and (self._sample is None or ev.counter != self._sample[0]):
            # a new sample of the gauge, at the (clock's) robot time it was received
            when = self.clock.now() - max(self.clock.bus_now() - ev.t, 0.0) * self.clock.scale
            self._sample = (ev.counter, when, ev.level)
            if self._readings is not None and self.wiring.battery is not None:
                self._readings.append((self.wiring.battery, self._robot_time(when), ev.level))
        self.depletion.after_event(self.machines.state_vector(), self.time_s)
        if skill is not None:
            skill.on_event(ev)

    def _on_depletion(self) -> None:
        """Seen once, counted once; the robot is carried to the dock and sits out its time."""
        self.metrics.depletions += 1
        self.depletion.seen(self.time_s, in_skill=self.current_skill is not None)
