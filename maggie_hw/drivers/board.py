"""What every board driver shares: a can.Listener for its own frames, heartbeat supervision.

A driver is given the bus, the codec, the clock, a sink for its events and the bus's drop
counter; it never opens a bus or starts a Notifier. ``on_message_received`` only decodes
and enqueues. Supervision: absent until the first heartbeat; ready while operational
heartbeats arrive; lost after 3 missing periods; fault when the board reports one; a
boot-up heartbeat after the board had been seen is a reset, reported, never resumed
silently. ``poll`` (called by the loop) is what notices a heartbeat that stopped.
"""

from __future__ import annotations

import math
import random
import threading
from collections.abc import Callable
from typing import Any

import can

from maggie_hw.clock import Clock
from maggie_hw.drivers.events import ABSENT, FAULT, LOST, READY, RESET, BoardHealth, BusFault, Event
from maggie_hw.protocol import Codec, DropCounter, FrameRejected

Sink = Callable[[Event], None]
MISSING_PERIODS = 3


class BoardDriver(can.Listener):
    board: str = ""                      # DBC node name: BASE, BATTERY, IR
    messages: tuple[str, ...] = ()       # the board's own frames this driver decodes

    def __init__(self, bus: can.BusABC, codec: Codec, clock: Clock, sink: Sink,
                 drops: DropCounter | None = None) -> None:
        self.bus = bus
        self.codec = codec
        self.clock = clock
        self.sink = sink
        self.drops = drops or DropCounter()
        self.heartbeat_name = f"{self.board}_Heartbeat"
        self.period_s = codec.cycle_s(self.heartbeat_name)
        self._handlers: dict[int, Callable[[dict[str, Any], float], None]] = {
            codec.frame_id(self.heartbeat_name): self._on_heartbeat}
        for name in self.messages:
            self._handlers[codec.frame_id(name)] = getattr(self, "_on_" + name.split("_", 1)[1].lower())
        self._lock = threading.Lock()
        self.health = ABSENT
        self.last_heartbeat: float | None = None
        # Start the command sequence anywhere, so that the first command of a restarted
        # service cannot be mistaken for the last one the board answered before.
        self._seq = random.randrange(256)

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

    def on_error(self, exc: Exception) -> None:
        self.sink(BusFault("listener_error", f"{self.board}: {exc}", self.clock.bus_now()))

    # -- supervision ------------------------------------------------------------------
    def _on_heartbeat(self, values: dict[str, Any], t: float) -> None:
        state, fault = values["NodeState"], values["Fault"]
        with self._lock:
            seen_before = self.last_heartbeat is not None
            self.last_heartbeat = t
            if state == "boot_up":
                new, detail = (RESET, "boot-up heartbeat: the board restarted") if seen_before \
                    else (self.health, "")
            elif fault == "fault" or state == "stopped":
                new, detail = FAULT, f"node state {state}, {fault}"
            elif state == "operational":
                new, detail = READY, ""
            else:
                new, detail = self.health if self.health != READY else FAULT, f"node state {state}"
            if self.health == RESET and new == READY:
                detail = "operational again after a reset"
            changed = new != self.health
            self.health = new
        if changed:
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
