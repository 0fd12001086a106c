"""Bus-wide bookkeeping: frames no driver knows, error frames, listener errors.

The board drivers ignore frames that are not theirs; this one listener sees every frame
once and counts those whose identifier is not in the DBC at all, and reports error
frames as events.
"""

from __future__ import annotations

import can

from maggie_hw.clock import Clock
from maggie_hw.drivers.board import Sink
from maggie_hw.drivers.events import BusFault
from maggie_hw.protocol import BAD_FRAME, UNKNOWN_ID, Codec, DropCounter


class BusMonitor(can.Listener):
    def __init__(self, codec: Codec, clock: Clock, sink: Sink, drops: DropCounter) -> None:
        self.known = {m.frame_id for m in codec.db.messages}
        self.clock = clock
        self.sink = sink
        self.drops = drops
        self.frames = 0

    def on_message_received(self, msg: can.Message) -> None:
        self.frames += 1
        if msg.is_error_frame:
            self.drops.add(BAD_FRAME)
            self.sink(BusFault("error_frame", f"0x{msg.arbitration_id:X}", self.clock.bus_now()))
        elif msg.is_extended_id or msg.arbitration_id not in self.known:
            self.drops.add(UNKNOWN_ID)

    def on_error(self, exc: Exception) -> None:
        self.sink(BusFault("listener_error", str(exc), self.clock.bus_now()))
