"""The robot adapter: the decision loop's environment, made of drivers, machines and skills.

It offers the fast simulator's interface (``reset``, ``step``, ``time_s``, ``take_metrics``),
so the same protocol runner drives the real robot or emulated boards unchanged. One thread
— the caller's — owns the object machines and the skill lifecycle; the drivers' listener
callbacks only enqueue events, which ``step`` consumes while the skill runs.

The robot's drives live here (they are the robot's, not the world's): growing drives move
with the clock, the energy drive follows the battery level the battery board reports, and
the wellbeing metrics are integrated along the way.
"""

from __future__ import annotations

import queue
import threading
from collections import deque
from typing import Any, Callable

from maggie_hw.clock import Clock
from maggie_hw.decision.drives import Drives
from maggie_hw.decision.observation import Observation
from maggie_hw.decision.wellbeing import Wellbeing
from maggie_hw.drivers.events import READY, BoardHealth, BusFault, Event
from maggie_hw.errors import MaggieError
from maggie_hw.fsm.objects import ObjectMachines
from maggie_hw.fsm.skill import SkillRun
from maggie_hw.robot.perception import LabPerception
from maggie_hw.robot.skills import LAB_SKILLS, Skill, SkillFactory, check_skills
from maggie_hw.robot.stack import RobotDrivers
from maggie_hw.scenario.model import Scenario
from maggie_hw.sim.metrics import PhaseMetrics

POLL_WALL_S = 0.02           # longest wall time between two looks at the queue


class BoardsNotReady(MaggieError):
    """The boards did not all send operational heartbeats in time."""


class RobotEnv:
    def __init__(self, scenario: Scenario, drivers: RobotDrivers, clock: Clock,
                 skills: dict[str, SkillFactory] | None = None) -> None:
        self.scenario = scenario
        self.drivers = drivers
        self.clock = clock
        self.skills = skills or LAB_SKILLS
        check_skills([a.name for a in scenario.actions], self.skills)
        self.machines = ObjectMachines(scenario)
        self.perception = LabPerception(scenario, self.machines)
        self.drives = Drives(scenario)
        self.wellbeing = Wellbeing.of(scenario)
        self.metrics = PhaseMetrics()
        self.health = {name: board.health for name, board in drivers.boards.items()}
        self.faults: deque[BusFault] = deque(maxlen=100)      # the latest bus faults
        self.events_seen = 0
        self._t0 = clock.now()
        self._t_drives = 0.0
        self._lost: set[str] = set()
        level = scenario.levels[0] if scenario.levels else None
        self._inactive_s = level.depletion.inactive_s if level and level.depletion else 0.0
        self.current: SkillRun | None = None
        self.current_skill: Skill | None = None
        self.estop = threading.Event()          # latched until released
        self._cancel_reason: str | None = None
        self.on_pump: Callable[[], None] | None = None   # e.g. the systemd watchdog ping

    # -- the environment interface --------------------------------------------------------
    @property
    def time_s(self) -> float:
        return self.clock.now() - self._t0

    def reset(self, seed: Any = None, timeout_s: float = 5.0) -> tuple[Observation, dict[str, Any]]:
        """Wait for every board to be ready and for their first status; start the drives at 0.

        ``seed`` is accepted for the interface's sake: the robot's world is not seeded.
        ``timeout_s`` is bus (wall) time."""
        self.drivers.pc.start_beating()
        deadline = self.clock.bus_now() + timeout_s
        while not (all(h == READY for h in self.health.values())
                   and self.drivers.battery.status is not None and self.drivers.base.status is not None
                   and self.drivers.ir.sound_db is not None):
            if self.clock.bus_now() > deadline:
                raise BoardsNotReady("boards not ready after %.1f s: %s" % (
                    timeout_s, ", ".join(f"{b} {h}" for b, h in self.health.items())))
            self.pump(self.clock.scale * POLL_WALL_S)
        self._t0 = self.clock.now()
        self._t_drives = 0.0
        self.drives.reset()
        self.metrics = PhaseMetrics()
        self.perception.depleted = False
        return self.observation(), {}

    def observation(self) -> Observation:
        self._advance_drives()
        return Observation(self.machines.state_vector(),
                           self.drives.values(self.perception.levels()), self.time_s)

    def take_metrics(self) -> PhaseMetrics:
        self._advance_drives()
        m, self.metrics = self.metrics, PhaseMetrics()
        return m

    def step(self, action: int) -> tuple[Observation, float, bool, bool, dict[str, Any]]:
        spec = self.scenario.actions[action]
        before = self.observation()
        run = SkillRun(spec.name, on_success=lambda: self._satisfy(spec.satisfies))
        self.current = run
        started = self.time_s
        mark = self._metrics_mark()
        if before.states[spec.obj] not in spec.from_states:
            run.refuse(reason=f"{spec.name} is not feasible in {self.machines.state_names()}")
            return before, 0.0, False, False, self._info(run, started, mark)
        self._cancel_reason = None
        if self.estop.is_set():
            run.cancel(reason="e-stop engaged")
            return before, 0.0, False, False, self._info(run, started, mark)
        skill = self.skills[spec.name](spec, self.drivers, self.perception)
        self.current_skill = skill
        run.launch()
        self.perception.depleted = False
        failure = skill.begin(self.clock.now())
        if failure:
            run.fail(reason=failure)
        while not run.done:
            now = self.clock.now()
            if self._cancel_reason is not None or self.estop.is_set():
                run.cancel(reason=self._cancel_reason or "e-stop")
                self.drivers.base.halt()
            elif self.perception.depleted:
                run.fail(reason="battery depleted")
            elif lost := self._lost.intersection(skill.boards):
                run.fail(reason=f"board {', '.join(sorted(lost))} lost")
            elif skill.ack_overdue():
                run.fail(reason="no acknowledgement")
            elif (out := skill.outcome(now)) is not None:
                status, reason = out
                run.reach_goal() if status == "succeeded" else run.fail(reason=reason)
            elif now > skill.deadline():
                run.fail(reason="deadline passed")
            else:
                wake = min(skill.next_due(), skill.deadline()) - now
                self.pump(min(max(wake, 0.0), self.clock.scale * POLL_WALL_S), skill)
        if self.perception.depleted:                # seen during the skill, or as it ended
            self.metrics.depletions += 1
            self.perception.depleted = False
            end = self.clock.now() + self._inactive_s
            while self.clock.now() < end:          # carried to the dock; inactive
                self.pump(min(end - self.clock.now(), self.clock.scale * POLL_WALL_S))
        after = self.observation()
        reward = self.wellbeing.reward(before.drives, after.drives)
        self.current = None
        self.current_skill = None
        return after, reward, False, False, self._info(run, started, mark)

    def request_cancel(self, reason: str) -> None:
        """Ask the running skill to cancel (any thread): no effects, the base halted."""
        self._cancel_reason = reason

    def engage_estop(self) -> None:
        """E-stop (any thread): halt the base at once, cancel the skill, latch until released."""
        self.estop.set()
        self.drivers.base.halt()
        self.request_cancel("e-stop")

    def release_estop(self) -> None:
        self.estop.clear()

    def close(self) -> None:
        self.drivers.pc.stop_beating()

    # -- internals ------------------------------------------------------------------------
    def _metrics_mark(self) -> PhaseMetrics:
        self._advance_drives()
        return self.metrics.mark()

    def _info(self, run: SkillRun, started: float, mark: PhaseMetrics) -> dict[str, Any]:
        self._advance_drives()
        return {"status": run.state, "reason": run.reason, "started_s": started,
                "ended_s": self.time_s, "effects_applied": run.effects_applied,
                **self.metrics.since(mark)}

    def _satisfy(self, drives: tuple[int, ...]) -> None:
        self._advance_drives()
        for d in drives:
            self.drives.satisfy(d, self._t_drives)

    def _advance_drives(self) -> None:
        t = self.time_s
        if t > self._t_drives:
            secure = self.wellbeing.secure
            value = self.wellbeing.value
            self.drives.advance(self._t_drives, t, self.perception.levels(),
                                lambda d0, d1, h: self.metrics.add_piece(value(d0), value(d1), h, secure))
            self._t_drives = t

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
        self.events_seen += 1
        # Drives grow up to the moment the world changed, then with the new battery level.
        self._advance_drives()
        if isinstance(ev, BoardHealth):
            self.health[ev.board] = ev.state
            if ev.state == READY:
                self._lost.discard(ev.board)
            else:
                self._lost.add(ev.board)
            return
        if isinstance(ev, BusFault):
            self.faults.append(ev)
            return
        self.perception.on_event(ev)
        if skill is not None:
            skill.on_event(ev)
