"""The lab's skills: each action of the scenario driven through the boards.

A skill sends its commands, watches driver events, and says when it has reached its goal
or failed; the robot adapter owns the lifecycle machine, deadlines and board health.
Timed skills last at least their scenario duration, as on the real robot.
"""

from __future__ import annotations

import math
from typing import Callable

from maggie_hw.drivers.events import BaseStatus, Event, IrAck
from maggie_hw.errors import ConfigError
from maggie_hw.robot.perception import LabPerception
from maggie_hw.robot.stack import RobotDrivers
from maggie_hw.scenario.model import ActionSpec
from maggie_hw.sim.world import FAILED, SUCCEEDED

ACK_TIMEOUT_PERIODS = 3           # heartbeat periods (bus time) to wait for an acknowledgement

Outcome = tuple[str, str]


class Skill:
    boards: tuple[str, ...] = ()

    def __init__(self, spec: ActionSpec, drivers: RobotDrivers, perception: LabPerception) -> None:
        self.spec = spec
        self.drivers = drivers
        self.perception = perception
        self.started = 0.0
        self.seq: int | None = None
        self.acked = False
        self.ack_deadline = math.inf

    def begin(self, now: float) -> str | None:
        """Send the first commands; a failure reason when that was not possible."""
        self.started = now
        return None

    def on_event(self, ev: Event) -> None:
        pass

    def outcome(self, now: float) -> Outcome | None:
        return None

    def next_due(self) -> float:
        """Robot time at which ``outcome`` may change without any event (inf if never)."""
        return self.started + self.spec.duration_s

    def deadline(self) -> float:
        return self.started + 2.0 * self.spec.duration_s + 30.0

    def _expect_ack(self, seq: int | None) -> str | None:
        if seq is None:
            return "command could not be sent"
        self.seq = seq
        clock = self.drivers.clock
        period = self.drivers.boards[self.boards[0]].period_s
        self.ack_deadline = clock.bus_now() + ACK_TIMEOUT_PERIODS * period
        return None

    def ack_overdue(self) -> bool:
        return not self.acked and self.drivers.clock.bus_now() > self.ack_deadline


class WaitSkill(Skill):
    """idle, remain: last the duration, then succeed."""

    def outcome(self, now: float) -> Outcome | None:
        return (SUCCEEDED, "") if now >= self.started + self.spec.duration_s else None


class BaseSkill(Skill):
    """Common to the skills that move the base: acknowledgement and navigation failures."""

    boards = ("BASE",)

    def __init__(self, *args) -> None:
        super().__init__(*args)
        self.nav: str | None = None
        self.failure: str | None = None

    def on_event(self, ev: Event) -> None:
        if isinstance(ev, BaseStatus) and self.seq is not None and ev.seq == self.seq:
            if ev.ack == "refused":
                self.acked = True
                self.failure = self.failure or "base refused the command"
            elif ev.ack == "accepted":
                self.acked = True
                self.nav = ev.nav
                if ev.nav == "failed":
                    self.failure = self.failure or "navigation failed"
                elif ev.nav == "halted":
                    self.failure = self.failure or "base halted"


class GoToPlayerSkill(BaseSkill):
    def begin(self, now: float) -> str | None:
        super().begin(now)
        return self._expect_ack(self.drivers.base.go_to("player"))

    def outcome(self, now: float) -> Outcome | None:
        if self.failure:
            return FAILED, self.failure
        if self.nav == "arrived" and self.perception.location == "near_player":
            return SUCCEEDED, ""
        return None

    def next_due(self) -> float:
        return math.inf


class ChargeSkill(BaseSkill):
    """Drive to the dock, wait for the charger contact, stay until the battery is full."""

    boards = ("BASE", "BATTERY")

    def begin(self, now: float) -> str | None:
        super().begin(now)
        self.level_at_start = self.perception.battery
        return self._expect_ack(self.drivers.base.go_to("dock"))

    def outcome(self, now: float) -> Outcome | None:
        if self.failure:
            return FAILED, self.failure
        target = self.spec.until.at_least if self.spec.until else 100.0
        if self.nav == "arrived" and self.perception.plugged and self.perception.battery >= target:
            return SUCCEEDED, ""
        return None

    def next_due(self) -> float:
        return math.inf

    def deadline(self) -> float:
        """The drive, then 1.5 times the charging time the scenario's charge rate predicts:
        a charger that stalls fails the skill instead of holding the robot forever."""
        until = self.spec.until
        if until is None:
            return self.started + 3.0 * self.spec.duration_s + 60.0
        level = self.perception.scenario.levels[until.level]
        rate = max([r.rate_per_s for r in level.rates] + [level.default_rate_per_s])
        expected = (until.at_least - self.level_at_start) / rate if rate > 0 else 0.0
        return self.started + 3.0 * self.spec.duration_s + 1.5 * expected + 60.0


class DanceSkill(BaseSkill):
    """Dance for the duration; it succeeds only if the music still plays at the end."""

    def begin(self, now: float) -> str | None:
        super().begin(now)
        return self._expect_ack(self.drivers.base.dance(self.spec.duration_s))

    def outcome(self, now: float) -> Outcome | None:
        if self.failure:
            return FAILED, self.failure
        if self.acked and self.nav == "idle":
            if self.perception.playing:
                return SUCCEEDED, ""
            return FAILED, "the music stopped before the end"
        return None

    def next_due(self) -> float:
        return math.inf


class IrSkill(Skill):
    """play / stop: send the IR code, then wait for the music to be heard to change."""

    boards = ("IR",)

    def __init__(self, spec: ActionSpec, drivers: RobotDrivers, perception: LabPerception,
                 code: str, playing_after: bool) -> None:
        super().__init__(spec, drivers, perception)
        self.code = code
        self.playing_after = playing_after
        self.failure: str | None = None

    def begin(self, now: float) -> str | None:
        super().begin(now)
        return self._expect_ack(self.drivers.ir.send_code(self.code))

    def on_event(self, ev: Event) -> None:
        if isinstance(ev, IrAck) and self.seq is not None and ev.seq == self.seq:
            self.acked = True
            if not ev.ok:
                self.failure = "IR emitter refused the code"

    def outcome(self, now: float) -> Outcome | None:
        if self.failure:
            return FAILED, self.failure
        if (self.acked and self.perception.playing == self.playing_after
                and now >= self.started + self.spec.duration_s):
            return SUCCEEDED, ""
        return None

    def deadline(self) -> float:
        return self.started + self.spec.duration_s + 10.0


SkillFactory = Callable[[ActionSpec, RobotDrivers, LabPerception], Skill]

LAB_SKILLS: dict[str, SkillFactory] = {
    "go_to_player": GoToPlayerSkill,
    "play": lambda s, d, p: IrSkill(s, d, p, "play", True),
    "stop": lambda s, d, p: IrSkill(s, d, p, "stop", False),
    "idle": WaitSkill,
    "dance": DanceSkill,
    "charge": ChargeSkill,
    "remain": WaitSkill,
}


def check_skills(actions: list[str], skills: dict[str, SkillFactory]) -> None:
    missing = [a for a in actions if a not in skills]
    if missing:
        raise ConfigError("the robot has no skill for action(s) " + ", ".join(missing)
                          + " (skills: " + ", ".join(sorted(skills)) + ")")
