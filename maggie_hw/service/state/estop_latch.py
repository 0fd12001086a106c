"""The e-stop's latch, on disk: engaged before it is acknowledged, cleared only by a release.

An e-stop is the service's first duty, and a latch held only in memory is cleared by any
restart — ``systemctl restart``, the unit's ``Restart=on-failure`` after a crash, a new
version — with nobody having released it. So the latch is a file of the state directory
(``estop.json``), written and synced (the file, then the directory) before the e-stop is
answered, whichever door it came by, and read before anything else when the service starts:
a service that starts latched starts held, says so first, and stops the base as soon as it
can reach it. Only an operator's release clears it, and the release too is on disk before
it is answered. ``--fresh`` sets the learning state aside, never this file.

Fail-safe both ways: a latch file that cannot be read (damaged, of a format this version
does not know) is a latch engaged, said on its line; an e-stop whose latch cannot be
written (a full or read-only disk) is engaged all the same — an e-stop is never refused —
and its answer says that a restart would not hold it.
"""

from __future__ import annotations

import json
import os
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from maggie_hw.errors import StateWriteError
from maggie_hw.service.state.layout import ESTOP_LATCH as LATCH
from maggie_hw.service.state.layout import STATE_MODE
from maggie_hw.storage import FULL, atomic_write_bytes, read_bounded

FORMAT = "maggie-hw e-stop latch 1"
MAX_BYTES = 4096


@dataclass(frozen=True)
class Engaged:
    """An e-stop engaged: by whom, when (UTC), and at what robot time (None: before the
    service knew where its robot time stands — it is filled in once it does)."""

    by: str
    utc: str
    robot_s: float | None = None

    def said(self) -> str:
        at = "robot time unknown" if self.robot_s is None else f"robot time {self.robot_s:.1f} s"
        return f"e-stop latched since {at} ({self.utc}) by {self.by}"

    def as_status(self) -> dict[str, Any]:
        return {"by": self.by, "utc": self.utc, "robot_s": self.robot_s}


def utc_now() -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())


class EstopLatch:
    """The latch of ``state_dir`` (any thread: engage and release are serialised)."""

    def __init__(self, state_dir: Path) -> None:
        self.path = Path(state_dir) / LATCH
        self._lock = threading.Lock()
        self.engaged: Engaged | None = None
        self.durable = True                 # what ``engaged`` says is what the file says
        self.problem = ""                   # why the file could not be read, if it could not

    def load(self) -> Engaged | None:
        """The latch as the file holds it (None: released, or never engaged)."""
        with self._lock:
            self.engaged = self._read()
            return self.engaged

    def _read(self) -> Engaged | None:
        if not os.path.lexists(self.path):
            return None
        try:
            raw = json.loads(read_bounded(self.path, MAX_BYTES, "the e-stop's latch"))
            if not isinstance(raw, dict) or raw.get("format") != FORMAT:
                raise ValueError(f"not a latch of format {FORMAT!r}")
            if not raw.get("engaged"):
                return None
            robot_s = raw.get("robot_s")
            return Engaged(str(raw["by"]), str(raw["utc"]),
                           None if robot_s is None else float(robot_s))
        except Exception as exc:            # damaged, foreign, unreadable: latched (fail safe)
            self.problem = f"{self.path}: cannot be read ({exc}); taken as an e-stop latched"
            return Engaged("an unreadable latch file", utc_now())

    def engage(self, by: str, robot_s: float | None) -> str | None:
        """Latch it (a second e-stop keeps the first one's time and author); None once it is
        on disk, else why it is not — engaged in memory all the same."""
        with self._lock:
            if self.engaged is not None and self.durable:
                return None
            if self.engaged is None:
                self.engaged = Engaged(by, utc_now(), robot_s)
            return self._write()

    def know_robot_time(self, robot_s: float) -> None:
        """An e-stop engaged before robot time was known happened at ``robot_s`` (robot time
        stands still until the robot is up)."""
        with self._lock:
            if self.engaged is not None and self.engaged.robot_s is None:
                self.engaged = Engaged(self.engaged.by, self.engaged.utc, robot_s)
                self._write()

    def release(self, by: str) -> None:
        """Clear it, on disk before it is answered; StateWriteError (still latched) if the
        release cannot be written."""
        with self._lock:
            if self.engaged is None and self.durable:
                return
            entry = {"format": FORMAT, "engaged": False, "released_by": by, "utc": utc_now()}
            try:
                atomic_write_bytes(self.path, (json.dumps(entry) + "\n").encode(), mode=STATE_MODE)
            except OSError as exc:
                raise StateWriteError(f"{self.path}: the release cannot be written ({exc.strerror}); "
                                      "the e-stop stays latched", disk_full=exc.errno in FULL) from None
            self.engaged, self.durable, self.problem = None, True, ""

    def _write(self) -> str | None:
        assert self.engaged is not None
        e = self.engaged
        entry = {"format": FORMAT, "engaged": True, "by": e.by, "utc": e.utc, "robot_s": e.robot_s}
        try:
            atomic_write_bytes(self.path, (json.dumps(entry) + "\n").encode(), mode=STATE_MODE)
        except OSError as exc:
            self.durable = False
            return (f"{self.path}: the latch cannot be written ({exc.strerror}): engaged now, "
                    "but a restart would not hold it")
        self.durable = True
        return None
