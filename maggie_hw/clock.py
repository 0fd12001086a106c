"""The one clock every wait reads: real, scaled (HIL) or manual (unit tests).

Two times are kept apart. *Robot time* (``now``) is what drives grow in and what skill
durations are measured in; a scaled clock runs it ``scale`` times faster than the wall.
*Bus time* (``bus_now``) is what the CAN protocol's periods are measured in (heartbeats,
their supervision, the base's command watchdog): on a real or scaled clock it is the
monotonic wall clock, because frames really travel at bus speed; on a manual clock both
move only when a test advances them, bus time ``1/scale`` as fast as robot time.

Everything that happens *by itself* over time also goes through the clock: periodic frames
(:meth:`Clock.send_periodic`), the dispatch of received frames to listeners
(:meth:`Clock.notifier`) and the emulated boards' physics (:meth:`Clock.start_ticker`).
On the real and scaled clocks these are python-can's own ``send_periodic`` and
``Notifier`` and a thread; on the manual clock they are events of one discrete-event
schedule, run in time order on the caller's thread whenever a wait lets time pass — so a
test of the whole stack is exact and does not depend on how busy the machine is.
"""

from __future__ import annotations

import contextlib
import heapq
import itertools
import math
import queue
import threading
import time
from abc import ABC, abstractmethod
from collections.abc import Callable, Iterable
from typing import Any, Protocol, TypeVar

import can

T = TypeVar("T")

# A ticker's work: do it, then say in how many robot seconds to do it again.
Tick = Callable[[], float]


NOTIFIER_WAIT_S = 0.05       # wall seconds; twenty idle wake-ups a second cost nothing


class PeriodicTask(Protocol):
    """What :meth:`Clock.send_periodic` returns (python-can's cyclic task, or the manual one)."""

    def stop(self) -> None: ...


class Dispatcher(Protocol):
    """What :meth:`Clock.notifier` returns (a ``can.Notifier``, or the manual one)."""

    def stop(self, timeout: float = 5.0) -> None: ...


class Ticker(Protocol):
    def wake(self) -> None:
        """Run the tick again as soon as possible (something changed)."""

    def stop(self) -> None: ...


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

    def get(self, q: queue.SimpleQueue[T] | queue.Queue[T], robot_timeout: float) -> T | None:
        """Next item of ``q``, or None after ``robot_timeout`` of robot time."""
        try:
            return q.get(timeout=max(robot_timeout, 0.0) / self.scale)
        except queue.Empty:
            return None

    def to_bus(self, robot_s: float) -> float:
        """The bus time that ``robot_s`` of robot time takes."""
        return robot_s / self.scale

    def longest_wait(self, wall_s: float) -> float:
        """Robot seconds a loop may wait before it looks around again (flags other threads
        set, a watchdog to ping): ``wall_s`` of wall time."""
        return wall_s * self.scale

    # -- what happens by itself ------------------------------------------------------------
    def send_periodic(self, bus: can.BusABC, msg: can.Message, period_s: float) -> PeriodicTask:
        """Send ``msg`` now and every ``period_s`` of bus time (python-can's broadcast manager)."""
        return bus.send_periodic(msg, period_s, store_task=False)

    def notifier(self, bus: can.BusABC, listeners: Iterable[can.Listener]) -> Dispatcher:
        """Dispatch what ``bus`` receives to ``listeners`` (a ``can.Notifier``). Its reader
        waits at most ``NOTIFIER_WAIT_S`` for a frame before it looks whether it is stopped:
        python-can's default of a second is a second of every close (a bus's ``recv`` is not
        woken by its shutdown)."""
        return can.Notifier(bus, list(listeners), timeout=NOTIFIER_WAIT_S)

    def start_ticker(self, name: str, tick: Tick, max_wait_bus_s: float) -> Ticker:
        """Run ``tick`` on a thread of its own, again after the robot seconds it returns but
        at least every ``max_wait_bus_s`` of wall time."""
        return _ThreadTicker(self, name, tick, max_wait_bus_s)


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


class _ThreadTicker:
    def __init__(self, clock: Clock, name: str, tick: Tick, max_wait_bus_s: float) -> None:
        self._clock = clock
        self._tick = tick
        self._max_wait = max_wait_bus_s
        self._stop = threading.Event()
        self._wake = threading.Event()
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            delay = self._tick()
            wait = min(self._max_wait, max(self._clock.to_bus(delay), 0.0))
            self._wake.wait(wait)
            self._wake.clear()

    def wake(self) -> None:
        self._wake.set()

    def stop(self) -> None:
        self._stop.set()
        self._wake.set()
        if self._thread is not threading.current_thread():
            self._thread.join(timeout=5)


class ManualClock(Clock):
    """Time moves only when ``advance`` is called or a wait lets it pass.

    A discrete-event schedule: periodic frames, tickers and timers run in time order (ties
    in the order they were scheduled) on the thread that waits, and after each of them every
    frame in flight is handed to its listeners, until nothing is left in flight. A wait
    returns at the exact moment its condition became true. Bus time moves ``1/scale`` as
    fast as robot time, as on a scaled clock. One thread drives a manual clock.
    """

    def __init__(self, start: float = 0.0, scale: float = 1.0) -> None:
        self.scale = float(scale)
        self._t = start
        self._timers: list[tuple[float, int, _Timer]] = []
        self._order = itertools.count()
        self._dispatchers: list[_ManualNotifier] = []

    def now(self) -> float:
        return self._t

    def bus_now(self) -> float:
        return self._t / self.scale

    # -- waiting ----------------------------------------------------------------------------
    def advance(self, robot_s: float) -> None:
        self._run_until(self._t + max(robot_s, 0.0), None)

    def sleep(self, robot_s: float) -> None:
        self.advance(robot_s)

    def get(self, q: queue.SimpleQueue[T] | queue.Queue[T], robot_timeout: float) -> T | None:
        self._run_until(self._t + max(robot_timeout, 0.0), lambda: not q.empty())
        try:
            return q.get_nowait()
        except queue.Empty:
            return None

    def longest_wait(self, wall_s: float) -> float:
        """No other thread runs: a wait need only end at its deadline or an event."""
        return math.inf

    def _run_until(self, end: float, done: Callable[[], bool] | None) -> None:
        self.deliver()
        while done is None or not done():
            if not self._timers or self._timers[0][0] > end:
                self._t = max(self._t, end)
                return
            due, _, timer = heapq.heappop(self._timers)
            if timer.cancelled:
                continue
            self._t = max(self._t, due)
            timer.fire()
            self.deliver()

    # -- scheduling ---------------------------------------------------------------------------
    def call_at(self, robot_t: float, fn: Callable[[], Any]) -> _Timer:
        """Run ``fn`` when robot time reaches ``robot_t``; the handle's ``cancel`` drops it."""
        timer = _Timer(fn)
        heapq.heappush(self._timers, (robot_t, next(self._order), timer))
        return timer

    def send_periodic(self, bus: can.BusABC, msg: can.Message, period_s: float) -> PeriodicTask:
        return _ManualPeriodic(self, bus, msg, period_s)

    def notifier(self, bus: can.BusABC, listeners: Iterable[can.Listener]) -> Dispatcher:
        n = _ManualNotifier(self, bus, list(listeners))
        self._dispatchers.append(n)
        return n

    def start_ticker(self, name: str, tick: Tick, max_wait_bus_s: float) -> Ticker:
        return _ManualTicker(self, tick)

    def deliver(self) -> None:
        """Hand every frame in flight to its listeners, until none is left."""
        moved = True
        while moved:
            moved = False
            for n in list(self._dispatchers):
                moved = n.drain() or moved


class _Timer:
    def __init__(self, fn: Callable[[], Any]) -> None:
        self.fn = fn
        self.cancelled = False

    def fire(self) -> None:
        self.fn()

    def cancel(self) -> None:
        self.cancelled = True


class _ManualPeriodic:
    """``send_periodic`` on a manual clock: the first frame now, then one every period."""

    def __init__(self, clock: ManualClock, bus: can.BusABC, msg: can.Message, period_s: float) -> None:
        self._clock, self._bus, self._msg = clock, bus, msg
        self._period = period_s * clock.scale
        self._timer: _Timer | None = None
        self._send()

    def _send(self) -> None:
        with contextlib.suppress(can.CanError):   # as python-can's cyclic task: again next period
            self._bus.send(self._msg)
        self._timer = self._clock.call_at(self._clock.now() + self._period, self._send)

    def stop(self) -> None:
        if self._timer is not None:
            self._timer.cancel()
            self._timer = None


class _ManualNotifier:
    """``can.Notifier`` on a manual clock: no thread; the clock hands frames over."""

    def __init__(self, clock: ManualClock, bus: can.BusABC, listeners: list[can.Listener]) -> None:
        self._clock, self.bus, self.listeners = clock, bus, listeners

    def drain(self) -> bool:
        """Dispatch every frame waiting on the bus; True if there was any. As with
        ``can.Notifier``, an exception goes to the listeners' ``on_error``."""
        moved = False
        while True:
            try:
                msg = self.bus.recv(0)
            except Exception as exc:
                self._error(exc)
                return moved                     # a failing bus is tried again at the next wait
            if msg is None:
                return moved
            moved = True
            for listener in self.listeners:
                try:
                    listener.on_message_received(msg)
                except Exception as exc:
                    self._error(exc)

    def _error(self, exc: Exception) -> None:
        for listener in self.listeners:
            with contextlib.suppress(NotImplementedError):      # can.Listener's "not handled"
                listener.on_error(exc)

    def stop(self, timeout: float = 5.0) -> None:
        if self in self._clock._dispatchers:
            self._clock._dispatchers.remove(self)
        for listener in self.listeners:
            listener.stop()


class _ManualTicker:
    def __init__(self, clock: ManualClock, tick: Tick) -> None:
        self._clock, self._tick = clock, tick
        self._timer: _Timer | None = None
        self._stopped = False
        self._schedule(clock.now())

    def _schedule(self, at: float) -> None:
        if self._timer is not None:
            self._timer.cancel()
        self._timer = self._clock.call_at(at, self._run)

    def _run(self) -> None:
        self._timer = None
        if self._stopped:
            return
        delay = self._tick()
        if delay != float("inf"):
            self._schedule(self._clock.now() + max(delay, 0.0))

    def wake(self) -> None:
        if not self._stopped:
            self._schedule(self._clock.now())

    def stop(self) -> None:
        self._stopped = True
        if self._timer is not None:
            self._timer.cancel()


MAX_TIME_SCALE = 100_000.0
"""Beyond this a 30 s skill lasts less wall time than one trip through the loop: the robot's
timing would be its own latency, not the scenario's."""


def time_scale_problem(scale: float) -> str | None:
    """Why ``scale`` cannot be a time scale, or None if it can."""
    if not math.isfinite(scale) or scale <= 0:
        return f"expected a finite number > 0, got {scale!r}"
    if scale > MAX_TIME_SCALE:
        return f"expected at most {MAX_TIME_SCALE:g} (robot seconds per wall second), got {scale!r}"
    return None


def make_clock(time_scale: float | None) -> Clock:
    """Real time for None or 1, scaled otherwise."""
    if time_scale is None or time_scale == 1:
        return RealClock()
    return ScaledClock(time_scale)
