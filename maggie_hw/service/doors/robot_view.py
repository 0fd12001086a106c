"""What the doors know of the robot, and how they ask it for something.

The doors process never reaches into the robot: it knows what the robot last published on
its channel (its status, and the counters the metrics show) and asks as any operator does —
a command on the control socket, with the caller's role and who they are (``as``, ``by``),
answered by the robot's own dispatcher; an e-stop by the e-stop's datagram, straight to the
socket no crowd can hold up.
"""

from __future__ import annotations

import threading
import time
from pathlib import Path
from typing import Any, Protocol

from maggie_hw.errors import MaggieError
from maggie_hw.service.doors.control_client import request
from maggie_hw.service.doors.estop import send_estop

COMMAND_TIMEOUT_S = 5.0


class RobotSide(Protocol):
    """What a door may read of the robot and ask of it."""

    def status(self) -> dict[str, Any] | None: ...
    def command(self, req: dict[str, Any]) -> dict[str, Any]: ...
    def estop(self, by: str) -> dict[str, Any]: ...


class RobotView:
    """The robot as the doors process sees it: the last status and counters the robot
    published (``update``, from the channel), and its two sockets."""

    def __init__(self, control: Path, estop_socket: Path) -> None:
        self.control, self.estop_socket = Path(control), Path(estop_socket)
        self._lock = threading.Lock()
        self._status: dict[str, Any] | None = None
        self._counters: dict[str, Any] = {}
        self.heard_at = 0.0                    # monotonic time of the last status

    def update(self, body: dict[str, Any]) -> None:
        with self._lock:
            self._status = body.get("status")
            self._counters = body.get("counters") or {}
            self.heard_at = time.monotonic()

    def status(self) -> dict[str, Any] | None:
        """The robot's last status (None before it said one)."""
        with self._lock:
            return None if self._status is None else dict(self._status)

    def counters(self) -> dict[str, Any]:
        with self._lock:
            return dict(self._counters)

    def command(self, req: dict[str, Any]) -> dict[str, Any]:
        """The control socket's reply to ``req`` (an error reply if it cannot be reached)."""
        try:
            return request(self.control, req, timeout=COMMAND_TIMEOUT_S)
        except MaggieError as exc:
            return {"ok": False, "error": str(exc)}

    def estop(self, by: str) -> dict[str, Any]:
        """The e-stop, by its datagram (sent again until answered, within its deadline)."""
        try:
            return send_estop(self.estop_socket, by=by)
        except MaggieError as exc:
            return {"ok": False, "error": str(exc)}
