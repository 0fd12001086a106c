"""The frame log of a run (``--can-log``): the whole conversation on the bus, at robot time.

A frame log is a listener on the same Notifier as the robot's drivers, and it hears the
frames the robot sends too: :class:`SentToo` is the robot's bus as the drivers see it, which
hands every frame it sends (commands, the PC's heartbeat) to the log as well, marked sent
(``is_rx`` false) — python-can's listeners hear only what a bus receives, and over a real
adapter the robot's own frames never come back.

Every frame is logged at robot time — the decision log's clock — so that a frame log and a
decision log line up, in lockstep and time-scaled runs as on the robot: the time the frame
was received or sent, on the robot's clock, from the moment the robot's time began (its
boards ready); those before it (the boards' boot-up, while the robot waited for them) are
held until then and logged at their (negative) robot time. A python-can format's timestamp
is that robot time; an MCAP log also keeps python-can's own timestamp (the bus's clock) in
each frame, and says so in its ``clocks`` record.

An exception in a listener ends the Notifier's receive thread — every board would be lost
because a log file could not take a frame (a full disk, a value its format cannot hold).
The guard ends the log with one warning instead, and the drivers go on.
"""

from __future__ import annotations

import copy
import logging
import threading
from collections.abc import Callable

import can

from maggie_hw.assembly.robot_timed import RobotTimed
from maggie_hw.errors import ConfigError

logger = logging.getLogger(__name__)


class GuardedLog(can.Listener):
    def __init__(self, logger: can.Listener, path: str, clock_now: Callable[[], float],
                 said_as: str = "") -> None:
        self.logger, self.path = logger, path
        self.said_as = said_as or f"warning: --can-log {path}"   # its warning's start
        self.frames = 0
        self.failed: Exception | None = None
        self._lock = threading.Lock()            # the notifier's thread and the robot's send
        self._clock = clock_now                  # the robot's clock, at which each frame came
        self._robot_at: Callable[[float], float | None] = lambda t: None
        self._held: list[tuple[float, can.Message]] = []   # before robot time began: (clock t, frame)

    def bind(self, robot_at: Callable[[float], float | None]) -> None:
        """How the robot's clock times become robot time (None before robot time has begun)."""
        with self._lock:
            self._robot_at = robot_at

    def on_message_received(self, msg: can.Message) -> None:
        self._log(msg, self._clock())

    def sent(self, msg: can.Message, clock_t: float) -> None:
        """A frame the robot sent (``SentToo``), as it was sent: at the clock's ``clock_t``
        (taken before it went out, so that no answer to it is logged before it)."""
        out = copy.copy(msg)
        out.is_rx = False
        self._log(out, clock_t)

    def _log(self, msg: can.Message, now: float) -> None:
        with self._lock:
            if self.failed is not None:
                return
            robot = self._robot_at(now)
            if robot is None:
                self._held.append((now, msg))
                return
            try:
                for t, held in self._held:
                    self._write(held, self._robot_at(t))
                self._held.clear()
                self._write(msg, robot)
            except Exception as exc:             # any writer's error ends the log, not the robot
                self.failed = exc
                logger.warning(f"{self.said_as}: stopped after {self.frames} frames: "
                               f"{type(exc).__name__}: {exc}")

    def _write(self, msg: can.Message, robot_s: float | None) -> None:
        if isinstance(self.logger, RobotTimed):
            self.logger.log(msg, robot_s)
        else:
            stamped = copy.copy(msg)
            if robot_s is not None:
                stamped.timestamp = robot_s
            self.logger.on_message_received(stamped)
        self.frames += 1

    def on_error(self, exc: Exception) -> None:
        """Errors of the bus are the drivers' to report, not the log's."""

    def stop(self) -> None:
        with self._lock:
            self.logger.stop()


Sent = Callable[[can.Message, float], None]       # a frame sent, and the clock's time it went


def sent_to_all(logs: list[GuardedLog]) -> Sent | None:
    """One ``sent_to`` telling each of ``logs`` (None for none)."""
    if not logs:
        return None

    def sent(msg: can.Message, t: float) -> None:
        for log in logs:
            log.sent(msg, t)
    return sent


class SentToo(can.BusABC):
    """A bus whose every sent frame is also handed to ``sent`` (the frame log) with the time it
    went (``clock_now`` just before): the robot's drivers send on it as on the bus itself;
    receiving, shutting down and the rest are the bus's. Periodic sends (the PC's heartbeat)
    go through ``send`` too (python-can's thread-based cyclic task). ``owns``: its shutdown
    shuts the bus too (one the robot reopened); else whoever opened the bus shuts it."""

    def __init__(self, bus: can.BusABC, sent: Sent, clock_now: Callable[[], float],
                 owns: bool = True) -> None:
        self.bus = bus
        self.owns = owns
        self._sent, self._now = sent, clock_now
        self.channel_info = f"{bus.channel_info} (its sent frames logged)"
        super().__init__(channel=self.channel_info)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        t = self._now()
        self.bus.send(msg, timeout)
        self._sent(msg, t)

    def recv(self, timeout: float | None = None) -> can.Message | None:
        return self.bus.recv(timeout)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return self.bus.recv(timeout), False

    def fileno(self) -> int:
        return self.bus.fileno()

    def shutdown(self) -> None:
        super().shutdown()
        if self.owns:
            self.bus.shutdown()


def open_frame_log(path: str, clock_now: Callable[[], float], said_as: str = "") -> GuardedLog:
    """``can.Logger(path)`` (the format from the suffix), or MCAP for ``.mcap``, guarded, the
    frames timed by the robot's clock ``clock_now``; ConfigError if it cannot be."""
    try:
        if path.endswith(".mcap"):
            from maggie_hw.assembly.mcap_log import CanMcapLog
            return GuardedLog(CanMcapLog(path), path, clock_now, said_as)
        return GuardedLog(can.Logger(path), path, clock_now, said_as)
    except (ValueError, OSError, ImportError, NotImplementedError) as exc:
        raise ConfigError(f"--can-log {path}: {exc}") from None
