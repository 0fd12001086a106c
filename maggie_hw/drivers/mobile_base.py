"""Driver of the mobile base: go to a place, dance, halt; navigation status.

Places are numbers on the wire (``Target``, ``Location``; 0 is none / elsewhere): which place
is which is the scenario's wiring, not the driver's business."""

from __future__ import annotations

from typing import Any

from maggie_hw.drivers.board import BoardDriver, Handler
from maggie_hw.drivers.events import BaseStatus


class MobileBaseDriver(BoardDriver):
    board = "BASE"

    def handlers(self) -> dict[str, Handler]:
        return {"BASE_Status": self._on_status}

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.status: BaseStatus | None = None

    def go_to(self, target: int) -> int | None:
        """Send a go-to to place number ``target``; the sequence number the ack will carry."""
        seq = self.next_seq()
        ok = self.send("BASE_Command", Command="go_to", Target=target, Duration=0.0, Seq=seq)
        return seq if ok else None

    def dance(self, duration_s: float) -> int | None:
        seq = self.next_seq()
        ok = self.send("BASE_Command", Command="dance", Target=0, Duration=duration_s, Seq=seq)
        return seq if ok else None

    def halt(self) -> int | None:
        seq = self.next_seq()
        ok = self.send("BASE_Command", Command="halt", Target=0, Duration=0.0, Seq=seq)
        return seq if ok else None

    def _on_status(self, values: dict[str, Any], t: float) -> None:
        status = BaseStatus(values["NavState"], int(values["Location"]), values["Seq"], values["Ack"], t)
        last = self.status
        self.status = status
        if last is None or (status.nav, status.location, status.seq, status.ack) != \
                (last.nav, last.location, last.seq, last.ack):
            self.sink(status)
