"""The one clock every wait reads: real, scaled (HIL) or manual (unit tests).

Two times are kept apart. *Robot time* (``now``) is what drives grow in and what skill
durations are measured in; a scaled clock runs it ``scale`` times faster than the wall.
*Bus time* (``bus_now``) is what the CAN protocol's periods are measured in (heartbeats,
their supervision, the base's command watchdog): on a real or scaled clock it is the
monotonic wall clock, because frames really travel at bus speed; on a manual clock both
move only when a test advances them.
"""

from __future__ import annotations

import queue
import threading
import time
from abc import ABC, abstractmethod
from typing import TypeVar

T = TypeVar("T")


class Clock(ABC):
    scale: float = 1.0

    @abstractmethod
    def now(self) -> float:
        """Robot time in seconds."""

    @abstractmethod
    def bus_now(self) -> float:
        """Bus (protocol) time in seconds."""

    def sleep(self, robot_s: float) -> None:
        """Wait ``robot_s`` of robot time."""
        if robot_s > 0:
            time.sleep(robot_s / self.scale)

    def get(self, q: "queue.SimpleQueue[T] | queue.Queue[T]", robot_timeout: float) -> T | None:
        """Next item of ``q``, or None after ``robot_timeout`` of robot time."""
        try:
            return q.get(timeout=max(robot_timeout, 0.0) / self.scale)
        except queue.Empty:
            return None

    def wait_event(self, event: threading.Event, robot_timeout: float) -> bool:
        return event.wait(max(robot_timeout, 0.0) / self.scale)

    def to_bus(self, robot_s: float) -> float:
        """The bus time that ``robot_s`` of robot time takes."""
        return robot_s / self.scale


class RealClock(Clock):
    def __init__(self) -> None:
        self.scale = 1.0
        self._t0 = time.monotonic()

    def now(self) -> float:
        return time.monotonic() - self._t0

    def bus_now(self) -> float:
        return time.monotonic()


class ScaledClock(Clock):
    """Robot time runs ``scale`` times faster than the wall (HIL: 6 robot-hours in seconds)."""

    def __init__(self, scale: float) -> None:
        if not scale > 0:
            raise ValueError(f"time scale must be > 0, got {scale}")
        self.scale = float(scale)
        self._t0 = time.monotonic()

    def now(self) -> float:
        return (time.monotonic() - self._t0) * self.scale

    def bus_now(self) -> float:
        return time.monotonic()


class ManualClock(Clock):
    """Time moves only when ``advance`` is called; waits return at once, advancing it.

    Bus time moves ``1/scale`` as fast as robot time, as on a scaled clock.
    """

    def __init__(self, start: float = 0.0, scale: float = 1.0) -> None:
        self.scale = float(scale)
        self._t = start
        self._lock = threading.Lock()

    def now(self) -> float:
        with self._lock:
            return self._t

    def bus_now(self) -> float:
        with self._lock:
            return self._t / self.scale

    def advance(self, robot_s: float) -> None:
        with self._lock:
            self._t += robot_s

    def sleep(self, robot_s: float) -> None:
        self.advance(max(robot_s, 0.0))

    def get(self, q, robot_timeout):
        try:
            return q.get_nowait()
        except queue.Empty:
            self.advance(max(robot_timeout, 0.0))
            return None

    def wait_event(self, event: threading.Event, robot_timeout: float) -> bool:
        if not event.is_set():
            self.advance(max(robot_timeout, 0.0))
        return event.is_set()


def make_clock(time_scale: float | None) -> Clock:
    """Real time for None or 1, scaled otherwise."""
    if time_scale is None or time_scale == 1:
        return RealClock()
    return ScaledClock(time_scale)
