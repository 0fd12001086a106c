"""Skills: each action of the scenario carried out through the boards, as the wiring says.

A skill sends its commands, watches driver events, and says when it has reached its goal
or failed; the robot adapter owns the lifecycle machine, deadlines and board health.
Timed skills last at least their scenario duration, as on the real robot. Which skill an
action is comes from the wiring (``maggie_hw.wiring``): a go-to, a charge, a dance, an IR
code or a wait.
"""

from __future__ import annotations

import math

from maggie_hw.drivers.events import BaseStatus, Event, IrAck
from maggie_hw.robot.board_drivers import RobotDrivers
from maggie_hw.robot.perception import BoardPerception
from maggie_hw.scenario.model import ActionSpec, until_patience_s
from maggie_hw.vocabulary import FAILED, SUCCEEDED
from maggie_hw.wiring import Charge, Dance, GoTo, IrCode, SkillKind, Wait

ACK_TIMEOUT_PERIODS = 3           # heartbeat periods (bus time) to wait for an acknowledgement
RUNNING_AT_MOST = 0.99            # the progress a running skill may show

Outcome = tuple[str, str]


class Skill:
    boards: tuple[str, ...] = ()           # the boards it needs: it fails if one is lost

    def __init__(self, spec: ActionSpec, drivers: RobotDrivers, perception: BoardPerception) -> None:
        self.spec = spec
        self.drivers = drivers
        self.perception = perception
        self.started = 0.0
        self.infrastructure = False        # it failed because a board did, not the world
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

    def progress(self, now: float) -> tuple[float | None, str]:
        """How far it is (0..1, or None where no fraction means anything) and what it waits
        for: by default its nominal duration gone by, never quite done while it runs."""
        d = self.spec.duration_s
        return (min(RUNNING_AT_MOST, (now - self.started) / d) if d > 0 else None), ""

    def ack_due(self) -> float:
        """Bus time by which the acknowledgement must have come (inf once it has)."""
        return math.inf if self.acked else self.ack_deadline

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

    boards: tuple[str, ...] = ("BASE",)

    def __init__(self, spec: ActionSpec, drivers: RobotDrivers, perception: BoardPerception) -> None:
        super().__init__(spec, drivers, perception)
        self.nav: str | None = None
        self.failure: str | None = None

    def on_event(self, ev: Event) -> None:
        if isinstance(ev, BaseStatus) and self.seq is not None and ev.seq == self.seq:
            if ev.ack == "refused":
                self.acked = True
                self._fail("base refused the command", infrastructure=True)
            elif ev.ack == "accepted":
                self.acked = True
                self.nav = ev.nav
                if ev.nav == "failed":
                    self._fail("navigation failed")
                elif ev.nav == "halted":
                    self._fail("base halted", infrastructure=True)    # its watchdog, a restart

    def _fail(self, reason: str, infrastructure: bool = False) -> None:
        if self.failure is None:
            self.failure, self.infrastructure = reason, infrastructure


class GoToSkill(BaseSkill):
    """Go to a place until the base has arrived and reports it is there."""

    def __init__(self, spec: ActionSpec, drivers: RobotDrivers, perception: BoardPerception,
                 kind: GoTo) -> None:
        super().__init__(spec, drivers, perception)
        self.kind = kind

    def begin(self, now: float) -> str | None:
        super().begin(now)
        return self._expect_ack(self.drivers.base.go_to(self.kind.place))

    def outcome(self, now: float) -> Outcome | None:
        if self.failure:
            return FAILED, self.failure
        if self.nav == "arrived" and self.perception.location == self.kind.place:
            return SUCCEEDED, ""
        return None

    def next_due(self) -> float:
        return math.inf


class ChargeSkill(BaseSkill):
    """Drive to the charger's place, wait for its contact, stay until the action's level
    target (the battery full) is reached."""

    boards = ("BASE", "BATTERY")

    def __init__(self, spec: ActionSpec, drivers: RobotDrivers, perception: BoardPerception,
                 kind: Charge) -> None:
        super().__init__(spec, drivers, perception)
        self.kind = kind
        self.level_at_start = 0.0
        self.level_at_plug: float | None = None      # where its progress counts from

    def _level(self) -> float:
        until = self.spec.until
        return self.perception.levels()[until.level] if until else self.perception.battery

    def begin(self, now: float) -> str | None:
        super().begin(now)
        self.level_at_start = self._level()
        return self._expect_ack(self.drivers.base.go_to(self.kind.place))

    def outcome(self, now: float) -> Outcome | None:
        if self.failure:
            return FAILED, self.failure
        reached = self.spec.until is None or self._level() >= self.spec.until.at_least
        if self.nav == "arrived" and self.perception.plugged and self.level_at_plug is None:
            self.level_at_plug = self._level()
        if self.nav == "arrived" and self.perception.plugged and reached:
            return SUCCEEDED, ""
        return None

    def next_due(self) -> float:
        return math.inf

    def progress(self, now: float) -> tuple[float | None, str]:
        """On its way, then waiting for the contact, then the level's way from where it began
        to its target (a charge's time is the battery's, not a nominal duration)."""
        place = self.perception.wiring.place_name(self.kind.place)
        if self.nav != "arrived":
            return None, f"on its way to {place}"
        if not self.perception.plugged:
            return None, f"at {place}, waiting for the charger's contact"
        until = self.spec.until
        if until is None:
            return super().progress(now)
        level = self._level()
        if self.level_at_plug is None:
            self.level_at_plug = level
        span = until.at_least - self.level_at_plug
        done = (level - self.level_at_plug) / span if span > 0 else 1.0
        name = self.perception.scenario.levels[until.level].name
        return min(RUNNING_AT_MOST, max(0.0, done)), f"{name} {level:.1f} of {until.at_least:g}"

    def deadline(self) -> float:
        """The drive, then 1.5 times the charging time the scenario's charge rate predicts
        (``until_patience_s``): a charger that stalls fails the skill instead of holding the
        robot forever."""
        until = self.spec.until
        if until is None:
            return self.started + 3.0 * self.spec.duration_s + 60.0
        level = self.perception.scenario.levels[until.level]
        return self.started + until_patience_s(self.spec, level, self.level_at_start)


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
    """Send the IR code, then the sound must be heard to have changed by the end of its
    duration (the music on after a play, off after a stop). Heard to change and then back
    (a CD that ended meanwhile), it fails then; never heard to change (a code the player
    missed), it fails ``patience_s`` later, its deadline: the frames may be late, but not
    that late."""

    boards = ("IR",)

    def __init__(self, spec: ActionSpec, drivers: RobotDrivers, perception: BoardPerception,
                 kind: IrCode) -> None:
        super().__init__(spec, drivers, perception)
        self.code = kind.code
        self.playing_after = kind.heard_after
        self.patience_s = kind.patience_s
        self.changed = False                # the music was heard as the code asks, at some point
        self.failure: str | None = None

    def begin(self, now: float) -> str | None:
        super().begin(now)
        return self._expect_ack(self.drivers.ir.send_code(self.code))

    def on_event(self, ev: Event) -> None:
        if isinstance(ev, IrAck) and self.seq is not None and ev.seq == self.seq:
            self.acked = True
            if not ev.ok:
                self.failure = "IR emitter refused the code"
                self.infrastructure = True
        if self.acked and self.perception.playing == self.playing_after:
            self.changed = True

    def outcome(self, now: float) -> Outcome | None:
        if self.failure:
            return FAILED, self.failure
        if not self.acked or now < self.started + self.spec.duration_s:
            return None
        if self.perception.playing == self.playing_after:
            return SUCCEEDED, ""
        if self.changed:
            return FAILED, "the music changed back before the end"
        return None                          # not heard yet: until the deadline

    def deadline(self) -> float:
        return self.started + self.spec.duration_s + self.patience_s


def make_skill(kind: SkillKind, spec: ActionSpec, drivers: RobotDrivers,
               perception: BoardPerception) -> Skill:
    """The skill that carries out ``spec``, of the kind the wiring gives it."""
    if isinstance(kind, GoTo):
        return GoToSkill(spec, drivers, perception, kind)
    if isinstance(kind, Charge):
        return ChargeSkill(spec, drivers, perception, kind)
    if isinstance(kind, IrCode):
        return IrSkill(spec, drivers, perception, kind)
    if isinstance(kind, Dance):
        return DanceSkill(spec, drivers, perception)
    if isinstance(kind, Wait):
        return WaitSkill(spec, drivers, perception)
    raise TypeError(f"unknown skill kind {kind!r}")
