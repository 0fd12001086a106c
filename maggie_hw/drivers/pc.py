"""The robot PC's own node: its heartbeat, sent by the clock's ``send_periodic`` (python-can's
broadcast manager on a real or scaled clock).

The base stops its motors when this heartbeat is missing for 0.5 s, so the heartbeat is
what proves to the hardware that the control software is alive.
"""

from __future__ import annotations

import can

from maggie_hw.clock import Clock, PeriodicTask
from maggie_hw.codec import Codec


class PcHeartbeat:
    def __init__(self, bus: can.BusABC, codec: Codec, clock: Clock) -> None:
        self.bus = bus
        self.codec = codec
        self.clock = clock
        self.period_s = codec.cycle_s("PC_Heartbeat")
        self._task: PeriodicTask | None = None

    @property
    def beating(self) -> bool:
        return self._task is not None

    def start_beating(self, announce: bool = True) -> None:
        """Heartbeats from now on, after a boot-up one if ``announce``."""
        if self._task is None:
            if announce:
                self.bus.send(self.codec.encode("PC_Heartbeat", NodeState="boot_up"))
            msg = self.codec.encode("PC_Heartbeat", NodeState="operational")
            self._task = self.clock.send_periodic(self.bus, msg, self.period_s)

    def stop_beating(self) -> None:
        if self._task is not None:
            self._task.stop()
            self._task = None
