"""One service per state directory: an exclusive lock held for the service's whole life.

Two services writing one journal would interleave their updates and leave a journal no
restart can replay. The lock is ``flock`` on ``maggied.lock`` in the state directory, with
the holder's pid written in it for the error message; the kernel drops it when the process
ends, however it ends, so a crash never leaves a stale lock behind.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
from pathlib import Path

from maggie_hw.errors import StateAccessError
from maggie_hw.service.state.layout import STATE_MODE
from maggie_hw.storage import FULL, passes

LOCK = "maggied.lock"


class StateLock:
    def __init__(self, state_dir: Path) -> None:
        self.path = Path(state_dir) / LOCK
        self._fd: int | None = None

    def acquire(self) -> None:
        try:
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, STATE_MODE)
        except OSError as exc:
            raise StateAccessError(f"{self.path}: cannot open the state directory's lock: "
                                   f"{exc.strerror}", disk_full=exc.errno in FULL,
                                   temporary=passes(exc, self.path)) from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 32, 0).decode(errors="replace").strip() or "unknown"
            os.close(fd)
            # under systemd a predecessor may still be ending: worth trying again (exit 75)
            raise StateAccessError(f"{self.path.parent}: in use by another maggied (pid {holder}); "
                                   "one service per state directory", temporary=True) from None
        self._fd = fd
        # who holds it, for the message above; on a full disk the lock holds without it
        with contextlib.suppress(OSError):
            os.ftruncate(fd, 0)
            os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)

    def release(self) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None
