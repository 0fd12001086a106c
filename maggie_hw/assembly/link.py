"""The robot's bus, kept: when its reads keep failing it is closed and opened again.

A USB-CAN adapter that glitched, a cable pulled and pushed back, a driver that wedged: the
bus object in hand may never read again, while opening the device afresh works. The bus
monitor says when reads keep failing; :class:`BusLink` then stops the Notifier, shuts the
bus, and tries to open it again — at once, then after 0.5, 1, 2 ... up to 30 s of bus time
between tries — and rebinds the drivers to the new bus. Nothing here waits: ``poll`` is
called by the loop (which keeps serving the watchdog and the socket meanwhile) and does at
most one step of that each time. The boards' own supervision then sees their heartbeats
come back.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import can

from maggie_hw.clock import Clock, Dispatcher
from maggie_hw.errors import MaggieError
from maggie_hw.robot.board_drivers import RobotDrivers

FIRST_BACKOFF_S = 0.5
MAX_BACKOFF_S = 30.0
UP, DOWN = "up", "down"

BusOpener = Callable[[], can.BusABC]


@dataclass(frozen=True)
class LinkChange:
    """What ``poll`` did, worth a line in the service's log."""

    state: str                  # up or down
    message: str


class BusLink:
    def __init__(self, drivers: RobotDrivers, clock: Clock, reopen: BusOpener,
                 owns_bus: bool = True, extra_listeners: list[can.Listener] | None = None) -> None:
        self.drivers = drivers
        self.clock = clock
        self._reopen = reopen
        self._owns = owns_bus               # shut the first bus when done (a reopened one always)
        self._listeners = drivers.listeners + list(extra_listeners or [])
        self.notifier: Dispatcher | None = clock.notifier(drivers.bus, self._listeners)
        self.state = UP
        self.reopens = 0                    # times the bus was opened again
        self.attempts = 0                   # failed tries since it went down
        self.down_since: float | None = None
        self.last_error = ""
        self._next_try = 0.0
        self._backoff = FIRST_BACKOFF_S

    def poll(self) -> LinkChange | None:
        """One step of keeping the bus (call often, from the loop)."""
        now = self.clock.bus_now()
        if self.state == UP:
            if not self.drivers.monitor.failing:
                return None
            self._take_down(now)
            return LinkChange(DOWN, f"the bus's reads keep failing ({self.last_error}); "
                                    "closing it to open it again")
        if now < self._next_try:
            return None
        try:
            bus = self._reopen()
        except MaggieError as exc:
            self.attempts += 1
            self.last_error = str(exc)
            self._next_try = now + self._backoff
            wait, self._backoff = self._backoff, min(2 * self._backoff, MAX_BACKOFF_S)
            return LinkChange(DOWN, f"reopening the bus failed (try {self.attempts}): {exc}; "
                                    f"next try in {wait:g} s")
        self._bring_up(bus)
        return LinkChange(UP, f"bus reopened after {now - (self.down_since or now):.1f} s "
                              f"(reopen {self.reopens})")

    def report(self) -> dict[str, Any]:
        return {"state": self.state, "reopens": self.reopens, "attempts": self.attempts,
                "read_errors": self.drivers.monitor.read_errors, "last_error": self.last_error}

    def close(self) -> None:
        self._stop_notifier()
        self.drivers.release()
        if self._owns:
            with contextlib.suppress(Exception):
                self.drivers.bus.shutdown()

    # -- internals ------------------------------------------------------------------------
    def _take_down(self, now: float) -> None:
        self.last_error = self.drivers.monitor.last_error
        self._stop_notifier()
        self.drivers.release()                  # its heartbeat task stops before the bus shuts
        if self._owns:
            with contextlib.suppress(Exception):      # a broken bus may fail to shut, too
                self.drivers.bus.shutdown()
        self._owns = True
        self.state, self.down_since = DOWN, now
        self.attempts, self._next_try, self._backoff = 0, now, FIRST_BACKOFF_S

    def _bring_up(self, bus: can.BusABC) -> None:
        self.drivers.rebind(bus)
        self.notifier = self.clock.notifier(bus, self._listeners)
        self.state, self.down_since = UP, None
        self.reopens += 1
        self.attempts = 0

    def _stop_notifier(self) -> None:
        if self.notifier is not None:
            with contextlib.suppress(Exception):
                self.notifier.stop()
            self.notifier = None
