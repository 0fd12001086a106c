"""Driver of the IR emitter board: send a code (a number: which is which is the scenario's
wiring); the room's sound level."""

from __future__ import annotations

from typing import Any

from maggie_hw.drivers.board import BoardDriver, Handler
from maggie_hw.drivers.events import IrAck, SoundLevel


class IrDriver(BoardDriver):
    board = "IR"

    def handlers(self) -> dict[str, Handler]:
        return {"IR_Ack": self._on_ack, "IR_Sound": self._on_sound}

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.sound_db: float | None = None

    def send_code(self, code: int) -> int | None:
        """Ask the emitter to send code number ``code``; the sequence number of the ack."""
        seq = self.next_seq()
        return seq if self.send("IR_Send", Code=code, Seq=seq) else None

    def _on_ack(self, values: dict[str, Any], t: float) -> None:
        self.sink(IrAck(values["Seq"], values["Result"] == "ok", t))

    def _on_sound(self, values: dict[str, Any], t: float) -> None:
        db = values["Level"]
        if db != self.sound_db:
            self.sound_db = db
            self.sink(SoundLevel(db, t))
