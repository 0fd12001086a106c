"""How far robot time has gone: no life of the service begins before anything the last one said.

Robot time goes on over the service's lives from where the last one ended. The journal and
the decision log say where their last update and step ended — but a robot held (paused,
e-stopped, waiting for a board) lives on without either being written, and a service
stopped after an hour held began its next life an hour back, under everything its status,
metrics and Foxglove had said. So the service keeps a mark (``robot_time.json``) of how far
robot time may have been said: before it says a robot time beyond the mark, it moves the
mark a little ahead of it (``AHEAD_WALL_S`` of wall time, in robot seconds), and a new life
begins at the mark if that is later than the journal and the log. A kill costs at most that
jump forward; a clean stop writes the exact time, synced.

The mark is one small record written in place (one ``pwrite``, no rename, no sync — the page
cache outlives the process that wrote it, which is what a kill needs); a power cut may lose
it, and robot time then goes on from the journal's last word, as before.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
from pathlib import Path

from maggie_hw.service.state.layout import ROBOT_TIME as MARK
from maggie_hw.service.state.layout import STATE_MODE

AHEAD_WALL_S = 0.5           # how far ahead of what is said the mark is moved (wall seconds)
RECORD = 64                  # bytes: one record, padded, written in place


class RobotTimeMark:
    def __init__(self, state_dir: Path, scale: float = 1.0) -> None:
        self.path = Path(state_dir) / MARK
        self.ahead_s = AHEAD_WALL_S * scale
        self.promised = -math.inf             # robot time up to which the mark holds
        self._fd: int | None = None

    def read(self) -> float:
        """The mark (0 where there is none, or none that reads: the journal's word stands)."""
        with contextlib.suppress(OSError, ValueError, TypeError, KeyError):
            value = float(json.loads(self.path.read_bytes()[:RECORD])["robot_s"])
            if math.isfinite(value) and value >= 0:
                return value
        return 0.0

    def keep(self, robot_s: float) -> None:
        """Before robot time ``robot_s`` is said anywhere: the mark is at or past it."""
        if robot_s > self.promised:
            ahead = robot_s + self.ahead_s
            if self._write(ahead):
                self.promised = ahead

    def settle(self, robot_s: float) -> None:
        """At a clean stop: the exact time, synced (the next life goes on from it)."""
        if self._write(max(robot_s, 0.0), sync=True):
            self.promised = robot_s

    def _write(self, robot_s: float, sync: bool = False) -> bool:
        """False (the mark as it was) where it cannot be written: a full disk holds the
        robot anyway, and the journal's word still bounds the next start."""
        record = json.dumps({"robot_s": robot_s}).encode().ljust(RECORD - 1) + b"\n"
        try:
            if self._fd is None:
                self._fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_CLOEXEC, STATE_MODE)
            os.pwrite(self._fd, record, 0)
            if sync:
                os.fsync(self._fd)
        except OSError:
            return False
        return True

    def close(self) -> None:
        if self._fd is not None:
            with contextlib.suppress(OSError):
                os.close(self._fd)
            self._fd = None
