"""What every board driver shares: a can.Listener for its own frames, heartbeat supervision.

A driver is given the bus, the codec, the clock, a sink for its events and the bus's drop
counter; it never opens a bus or starts a Notifier. ``on_message_received`` only decodes
and enqueues. Supervision, on CiA 301 heartbeats and emergencies: absent until the first
heartbeat; ready while operational heartbeats arrive; lost after 3 missing periods; fault
while the board's last emergency holds an error code (until one with code 0) or its NMT
state is stopped; a boot-up heartbeat after the board had been seen is a reset, reported,
never resumed silently. ``poll`` (called by the loop) is what notices a heartbeat that
stopped.
"""

from __future__ import annotations

import math
import random
import threading
from collections.abc import Callable
from typing import Any

import can

from maggie_hw.clock import Clock
from maggie_hw.codec import Codec, DropCounter, FrameRejected
from maggie_hw.drivers.events import (
    ABSENT,
    FAULT,
    LOST,
    NOT_READY,
    READY,
    RESET,
    BoardHealth,
    BusFault,
    Event,
)

Sink = Callable[[Event], None]
MISSING_PERIODS = 3


Handler = Callable[[dict[str, Any], float], None]


class BoardDriver(can.Listener):
    board: str = ""                      # DBC node name: BASE, BATTERY, IR

    def __init__(self, bus: can.BusABC, codec: Codec, clock: Clock, sink: Sink,
                 drops: DropCounter | None = None) -> None:
        self.bus = bus
        self.codec = codec
        self.clock = clock
        self.sink = sink
        self.drops = drops or DropCounter()
        self.heartbeat_name = f"{self.board}_Heartbeat"
        self.period_s = codec.cycle_s(self.heartbeat_name)
        # every frame this driver reads, by DBC name, and who handles it: one table to grep
        handlers: dict[str, Handler] = {self.heartbeat_name: self._on_heartbeat,
                                        f"{self.board}_Emergency": self._on_emergency,
                                        **self.handlers()}
        self._handlers = {codec.frame_id(name): h for name, h in handlers.items()}
        self._lock = threading.Lock()
        self.health = ABSENT
        self.last_heartbeat: float | None = None
        self.node_state = ""                # the NMT state of its last heartbeat
        self.error_code = 0                 # of its last emergency (0: none, or over)
        # Start the command sequence anywhere, so that the first command of a restarted
        # service cannot be mistaken for the last one the board answered before.
        self._seq = random.randrange(256)

    def handlers(self) -> dict[str, Handler]:
        """The board's own frames (beyond its heartbeat and emergency), by DBC name, and
        their handlers."""
        return {}

    # -- can.Listener -----------------------------------------------------------------
    def on_message_received(self, msg: can.Message) -> None:
        handler = self._handlers.get(msg.arbitration_id)
        if handler is None:
            return                       # another node's frame; the bus monitor counts unknown ones
        try:
            _, values = self.codec.decode(msg)
        except FrameRejected as exc:
            self.drops.add(exc.reason)
            return
        handler(values, self.clock.bus_now())

    # -- supervision ------------------------------------------------------------------
    def _on_heartbeat(self, values: dict[str, Any], t: float) -> None:
        state = values["NodeState"]
        with self._lock:
            seen_before = self.last_heartbeat is not None
            self.last_heartbeat = t
            self.node_state = state
            if state == "boot_up":
                self.error_code = 0              # a restarted board's faults went with it
                new, detail = (RESET, "boot-up heartbeat: the board restarted") if seen_before \
                    else (self.health, "")
            elif self.error_code:
                new, detail = FAULT, f"emergency 0x{self.error_code:04X}"
            elif state == "operational":
                new, detail = READY, ""
            else:                                  # stopped, pre-operational: an NMT command's
                new, detail = NOT_READY, f"node state {state}"
            if self.health == RESET and new == READY:
                detail = "operational again after a reset"
            self._become(new, detail, t)

    def _on_emergency(self, values: dict[str, Any], t: float) -> None:
        """A CiA 301 emergency: a fault (error code not 0), or its end (error code 0)."""
        code, register = values["ErrorCode"], values["ErrorRegister"]
        with self._lock:
            self.error_code = code
            if code:
                self._become(FAULT, f"emergency 0x{code:04X}, error register 0x{register:02X}", t)
            elif self.health == FAULT and self.node_state == "operational":
                self._become(READY, "the fault is over", t)

    def _become(self, new: str, detail: str, t: float) -> None:
        """(with the lock held) Move to health ``new``, telling the loop if it changed."""
        if new != self.health:
            self.health = new
            self.sink(BoardHealth(self.board, new, detail, t))

    def poll(self) -> None:
        """Notice a heartbeat missing for 3 periods (call from the loop, often)."""
        now = self.clock.bus_now()
        with self._lock:
            if self.health in (ABSENT, LOST) or self.last_heartbeat is None:
                return
            if now - self.last_heartbeat <= MISSING_PERIODS * self.period_s:
                return
            self.health = LOST
        self.sink(BoardHealth(self.board, LOST, f"no heartbeat for {now - self.last_heartbeat:.2f} s", now))

    def lost_due(self) -> float:
        """Bus time after which ``poll`` will find the heartbeat missing (inf while it
        cannot be: not seen yet, or already lost)."""
        with self._lock:
            if self.health in (ABSENT, LOST) or self.last_heartbeat is None:
                return math.inf
            return self.last_heartbeat + MISSING_PERIODS * self.period_s

    @property
    def ready(self) -> bool:
        return self.health == READY

    # -- commands ---------------------------------------------------------------------
    def next_seq(self) -> int:
        self._seq = (self._seq + 1) % 256
        return self._seq

    def send(self, name: str, **signals: Any) -> bool:
        """Encode and send; a bus error becomes a BusFault event and False, never an exception."""
        try:
            self.bus.send(self.codec.encode(name, **signals))
            return True
        except can.CanError as exc:
            self.sink(BusFault("send_failed", f"{name}: {exc}", self.clock.bus_now()))
            return False
