"""The robot's drivers on one bus, sharing one event queue and one drop counter.

Library code: it is handed a bus (any ``can.BusABC``) and gives back its listeners for the
caller's Notifier; it never opens a bus or starts a Notifier itself.
"""

from __future__ import annotations

import queue

import can

from maggie_hw.clock import Clock
from maggie_hw.codec import Codec, DropCounter
from maggie_hw.drivers import BatteryDriver, BusMonitor, IrDriver, MobileBaseDriver, PcHeartbeat
from maggie_hw.drivers.board import BoardDriver
from maggie_hw.drivers.events import Event


class RobotDrivers:
    def __init__(self, bus: can.BusABC, clock: Clock, codec: Codec | None = None) -> None:
        self.bus = bus
        self.clock = clock
        self.codec = codec or Codec()
        self.events: queue.SimpleQueue[Event] = queue.SimpleQueue()
        self.drops = DropCounter()
        sink = self.events.put
        self.base = MobileBaseDriver(bus, self.codec, clock, sink, self.drops)
        self.battery = BatteryDriver(bus, self.codec, clock, sink, self.drops)
        self.ir = IrDriver(bus, self.codec, clock, sink, self.drops)
        self.monitor = BusMonitor(self.codec, clock, sink, self.drops)
        self.pc = PcHeartbeat(bus, self.codec, clock)
        self._was_beating = False           # the heartbeat, stopped while the bus is reopened

    @property
    def boards(self) -> dict[str, BoardDriver]:
        return {"BASE": self.base, "BATTERY": self.battery, "IR": self.ir}

    @property
    def listeners(self) -> list[can.Listener]:
        return [self.base, self.battery, self.ir, self.monitor]

    def release(self) -> None:
        """Before the bus is shut: nothing sends on it any more. The PC heartbeat is a task
        of its own thread on a real clock; left running it would send on a shut bus and die
        there with a traceback. ``rebind`` starts it again on the new bus."""
        self._was_beating = self._was_beating or self.pc.beating
        self.pc.stop_beating()

    def rebind(self, bus: can.BusABC) -> None:
        """Carry on over ``bus`` (a reopened bus): every driver sends on it from now on, and
        the PC heartbeat goes on there, without a boot-up — this software did not restart."""
        beating, self._was_beating = self._was_beating or self.pc.beating, False
        self.pc.stop_beating()
        self.bus = bus
        for driver in self.boards.values():
            driver.bus = bus
        self.pc.bus = bus
        self.monitor.reset()
        if beating:
            self.pc.start_beating(announce=False)

    def poll(self) -> None:
        """Heartbeat supervision of every board."""
        for board in self.boards.values():
            board.poll()
