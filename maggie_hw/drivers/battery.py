"""Driver of the battery acquisition board: level, voltage, current, charger contact, the
protection's cut-off and the gauge's sample counter. A status is passed on when any of them
but voltage and current changes: a new sample (its counter), even one that reads the same,
is a new reading."""

from __future__ import annotations

from typing import Any

from maggie_hw.drivers.board import BoardDriver, Handler
from maggie_hw.drivers.events import BatteryStatus


class BatteryDriver(BoardDriver):
    board = "BATTERY"

    def handlers(self) -> dict[str, Handler]:
        return {"BATTERY_Status": self._on_status}

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.status: BatteryStatus | None = None

    def _on_status(self, values: dict[str, Any], t: float) -> None:
        status = BatteryStatus(values["Level"], values["Voltage"], values["Current"],
                               values["Charger"] == "plugged", t, values["Cutoff"] == "on",
                               int(values["Counter"]))
        last = self.status
        self.status = status
        if last is None or (status.level, status.plugged, status.cutoff, status.counter) != \
                (last.level, last.plugged, last.cutoff, last.counter):
            self.sink(status)
