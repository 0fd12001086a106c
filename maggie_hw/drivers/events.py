"""What the drivers tell the control loop: decoded, typed events.

Listener callbacks run on the Notifier's thread; they only decode a frame and put one of
these records on the loop's queue. Everything else happens on the loop's own thread.
Every event carries the bus time it was received at.
"""

from __future__ import annotations

from dataclasses import dataclass

# Board health, as heartbeat supervision sees it.
ABSENT = "absent"      # no heartbeat seen yet
READY = "ready"        # operational heartbeats arriving
LOST = "lost"          # heartbeat missing for 3 periods
FAULT = "fault"        # an emergency with an error code (until one with code 0)
NOT_READY = "not ready"  # heartbeat says stopped or pre-operational (NMT): told to, not broken
RESET = "reset"        # a boot-up heartbeat after the board had been seen: it restarted


@dataclass(frozen=True)
class BoardHealth:
    board: str
    state: str
    detail: str
    t: float


@dataclass(frozen=True)
class BaseStatus:
    nav: str               # idle, moving, arrived, failed, dancing, halted
    location: int          # the place the base is at, by its number (0: elsewhere)
    seq: int
    ack: str               # none, accepted, refused
    t: float


@dataclass(frozen=True)
class BatteryStatus:
    level: float           # % as the gauge reads it
    voltage: float
    current: float
    plugged: bool
    t: float
    cutoff: bool = False   # the battery ran flat: the robot is down (carried to the dock)
    counter: int = -1      # the gauge's sample counter: a new value is a new reading


@dataclass(frozen=True)
class IrAck:
    seq: int
    ok: bool
    t: float


@dataclass(frozen=True)
class SoundLevel:
    db: float
    t: float


@dataclass(frozen=True)
class BusFault:
    kind: str              # error_frame, send_failed, read_error, bus_failing
    detail: str
    t: float


@dataclass(frozen=True)
class Wakeup:
    """Not from a board: put on the queue by another thread so the loop looks at once."""

    reason: str


Event = BoardHealth | BaseStatus | BatteryStatus | IrAck | SoundLevel | BusFault | Wakeup
