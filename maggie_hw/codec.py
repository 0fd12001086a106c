"""The CAN protocol: the shipped DBC file, encoding and checked decoding with cantools.

``maggie.dbc`` is the single source of truth for every frame; nothing in maggie-hw packs
bytes by hand. Decoding checks what cantools alone does not: the exact length, that enum
signals carry a defined value and that scaled values lie within the DBC's range. A frame
that fails a check raises :class:`FrameRejected` with the reason it is counted under;
drivers count and drop such frames and never let them reach the control loop.
"""

from __future__ import annotations

import threading
from collections import Counter
from functools import lru_cache
from importlib import resources
from typing import Any

import can
import cantools
from cantools.database.can import Database, Message

from maggie_hw.errors import MaggieError

# Drop reasons, as counted.
UNKNOWN_ID = "unknown_id"
WRONG_LENGTH = "wrong_length"
OUT_OF_RANGE = "out_of_range"
BAD_FRAME = "bad_frame"          # remote, extended or error frame where a data frame belongs


class FrameRejected(MaggieError):
    def __init__(self, reason: str, detail: str) -> None:
        self.reason = reason
        super().__init__(f"{reason}: {detail}")


@lru_cache(maxsize=1)
def load_database() -> Database:
    """The shipped DBC, parsed strictly (overlapping signals or bad ranges fail here)."""
    text = (resources.files("maggie_hw") / "maggie.dbc").read_text(encoding="utf-8")
    db = cantools.database.load_string(text, database_format="dbc", strict=True)
    assert isinstance(db, Database)
    return db


class Codec:
    """Encode by message name; decode any frame with the checks described above."""

    def __init__(self, db: Database | None = None) -> None:
        self.db = db or load_database()
        self._by_id: dict[int, Message] = {m.frame_id: m for m in self.db.messages}
        self._by_name: dict[str, Message] = {m.name: m for m in self.db.messages}

    def message(self, name: str) -> Message:
        return self._by_name[name]

    def frame_id(self, name: str) -> int:
        return self._by_name[name].frame_id

    def cycle_s(self, name: str) -> float:
        return (self._by_name[name].cycle_time or 0) / 1000.0

    def encode(self, name: str, **signals: Any) -> can.Message:
        m = self._by_name[name]
        data = m.encode(signals, strict=True)
        return can.Message(arbitration_id=m.frame_id, data=data, is_extended_id=False)

    def decode(self, msg: can.Message) -> tuple[str, dict[str, Any]]:
        if msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id:
            raise FrameRejected(BAD_FRAME, f"id 0x{msg.arbitration_id:X}")
        m = self._by_id.get(msg.arbitration_id)
        if m is None:
            raise FrameRejected(UNKNOWN_ID, f"id 0x{msg.arbitration_id:X}")
        if len(msg.data) != m.length:
            raise FrameRejected(WRONG_LENGTH, f"{m.name}: {len(msg.data)} bytes, expected {m.length}")
        decoded = m.decode(bytes(msg.data), decode_choices=True)
        assert isinstance(decoded, dict)                 # a plain message, not a container
        values: dict[str, Any] = {}
        for sig in m.signals:
            v = decoded[sig.name]
            if sig.choices:
                if isinstance(v, (int, float)):
                    raise FrameRejected(OUT_OF_RANGE, f"{m.name}.{sig.name}: undefined value {v}")
                values[sig.name] = str(v)
                continue
            assert isinstance(v, (int, float))
            if (sig.minimum is not None and v < sig.minimum - 1e-9) or \
                    (sig.maximum is not None and v > sig.maximum + 1e-9):
                raise FrameRejected(OUT_OF_RANGE, f"{m.name}.{sig.name}: {v} outside "
                                                  f"[{sig.minimum}, {sig.maximum}]")
            values[sig.name] = v
        return m.name, values


class DropCounter:
    """Frames dropped, per reason; shared by the listeners of one bus, thread-safe."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._counts: Counter[str] = Counter()

    def add(self, reason: str) -> None:
        with self._lock:
            self._counts[reason] += 1

    def snapshot(self) -> dict[str, int]:
        with self._lock:
            return dict(self._counts)

    @property
    def total(self) -> int:
        with self._lock:
            return sum(self._counts.values())
