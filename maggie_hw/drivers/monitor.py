"""Bus-wide bookkeeping: frames no driver knows, error frames, reads that fail.

The board drivers ignore frames that are not theirs; this one listener sees every frame
once and counts those whose identifier is not in the DBC at all, and reports error
frames as events. It keeps what emulated boards say of their clock (``SIM_Clock``: their
time scale; real boards never send it). It is also the one listener that hears the Notifier's read errors: a
bus whose reads fail ``FAILING_READS`` times in a row with no frame between is *failing*
(one event says so) — whoever opened the bus decides to reopen it.
"""

from __future__ import annotations

import can

from maggie_hw.clock import Clock
from maggie_hw.codec import BAD_FRAME, UNKNOWN_ID, Codec, DropCounter, FrameRejected
from maggie_hw.drivers.board import Sink
from maggie_hw.drivers.events import BusFault

FAILING_READS = 5


class BusMonitor(can.Listener):
    def __init__(self, codec: Codec, clock: Clock, sink: Sink, drops: DropCounter) -> None:
        self.known = {m.frame_id for m in codec.db.messages}
        self.codec = codec
        self._sim_clock = codec.frame_id("SIM_Clock")
        self.boards_scale: float | None = None     # what emulated boards say their time scale is
        self.clock = clock
        self.sink = sink
        self.drops = drops
        self.frames = 0
        self.read_errors = 0            # in all
        self.failed_in_a_row = 0        # since the last frame
        self.last_error = ""

    @property
    def failing(self) -> bool:
        return self.failed_in_a_row >= FAILING_READS

    def reset(self) -> None:
        """A fresh bus: nothing has failed on it yet."""
        self.failed_in_a_row = 0

    def on_message_received(self, msg: can.Message) -> None:
        self.frames += 1
        self.failed_in_a_row = 0
        if msg.is_error_frame:
            self.drops.add(BAD_FRAME)
            self.sink(BusFault("error_frame", f"0x{msg.arbitration_id:X}", self.clock.bus_now()))
        elif msg.is_extended_id or msg.arbitration_id not in self.known:
            self.drops.add(UNKNOWN_ID)
        elif msg.arbitration_id == self._sim_clock:
            try:
                self.boards_scale = float(self.codec.decode(msg)[1]["TimeScale"])
            except FrameRejected as exc:
                self.drops.add(exc.reason)

    def on_error(self, exc: Exception) -> None:
        self.read_errors += 1
        self.failed_in_a_row += 1
        self.last_error = f"{type(exc).__name__}: {exc}"
        if self.failed_in_a_row == 1 or self.failed_in_a_row == FAILING_READS:
            kind = "bus_failing" if self.failing else "read_error"
            self.sink(BusFault(kind, f"{type(exc).__name__}: {exc}", self.clock.bus_now()))
