"""The robot PC's own node: its heartbeat, sent with python-can's ``send_periodic``.

The base stops its motors when this heartbeat is missing for 0.5 s, so the heartbeat is
what proves to the hardware that the control software is alive.
"""

from __future__ import annotations

import can

from maggie_hw.protocol import Codec


class PcHeartbeat:
    def __init__(self, bus: can.BusABC, codec: Codec) -> None:
        self.bus = bus
        self.codec = codec
        self.period_s = codec.cycle_s("PC_Heartbeat")
        self._task: can.broadcastmanager.CyclicSendTaskABC | None = None

    def start_beating(self) -> None:
        if self._task is None:
            self.bus.send(self.codec.encode("PC_Heartbeat", NodeState="boot_up", Fault="ok"))
            msg = self.codec.encode("PC_Heartbeat", NodeState="operational", Fault="ok")
            self._task = self.bus.send_periodic(msg, self.period_s, store_task=False)

    def stop_beating(self) -> None:
        if self._task is not None:
            self._task.stop()
            self._task = None

    @property
    def beating(self) -> bool:
        return self._task is not None
