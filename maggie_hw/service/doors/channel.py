"""The robot's feed to the doors process: one Unix SEQPACKET socket pair, never waited on.

The robot publishes what the doors show — its status, each step's row, the plans it swaps
in, the frames on its bus — and goes on: ``Feed.send`` never blocks. A message the doors
process has not made room for (it fell behind: a crowd at its doors, a loaded PC, its lower
CPU weight) is dropped and counted by kind; the next status replaces it anyway. The doors
process says back only what its doors are doing (``report``), which the robot reads without
waiting, a few messages at a time: nothing it says can hold the robot up.

A message is its kind, a space, and one JSON document; a SEQPACKET socket keeps each one
whole, so there is no framing to get wrong, and the kernel bounds what is queued.
"""

from __future__ import annotations

import contextlib
import errno
import json
import select
import socket
import time
from collections import Counter
from collections.abc import Callable
from typing import Any

from maggie_hw.jsontext import strict_dumps

MAX_MESSAGE = 256 * 1024        # a status of a planner with many estimates is tens of KB
BUFFER = 1024 * 1024            # what each end asks the kernel to queue (it may give less)
REPORTS_PER_POLL = 8            # reports the robot reads at one look, at most


def channel_pair() -> tuple[socket.socket, socket.socket]:
    """(the robot's end, the doors process's end), the second inheritable."""
    robot, doors = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
    for end in (robot, doors):
        for option in (socket.SO_SNDBUF, socket.SO_RCVBUF):
            with contextlib.suppress(OSError):
                end.setsockopt(socket.SOL_SOCKET, option, BUFFER)
    doors.set_inheritable(True)
    return robot, doors


def encode(kind: str, body: Any) -> bytes:
    return kind.encode() + b" " + strict_dumps(body).encode()


def decode(data: bytes) -> tuple[str, Any]:
    """(kind, body); ValueError for what is not a message."""
    kind, sep, body = data.partition(b" ")
    if not sep:
        raise ValueError("a message without a body")
    return kind.decode("ascii"), json.loads(body)


class Feed:
    """The robot's end: ``send`` drops rather than waits; ``reports`` reads without waiting."""

    def __init__(self, sock: socket.socket, now: Callable[[], float] = time.monotonic) -> None:
        self.sock, self.now = sock, now
        sock.setblocking(False)
        self.dropped: Counter[str] = Counter()
        self.sent = 0
        self.closed = False                 # the doors process is gone (its end closed)
        self.behind_since: float | None = None    # monotonic time of the first drop in a row

    def send(self, kind: str, body: Any) -> bool:
        if self.closed:
            self.dropped[kind] += 1
            return False
        data = encode(kind, body)
        if len(data) > MAX_MESSAGE:
            self.dropped[f"{kind} (too large)"] += 1
            return False
        try:
            self.sock.send(data)
        except (BlockingIOError, InterruptedError):
            self._behind(kind)
            return False
        except OSError as exc:
            if exc.errno in (errno.EMSGSIZE, errno.ENOBUFS):
                self._behind(kind)
            else:                           # EPIPE, ECONNRESET: nobody reads it any more
                self.closed = True
                self.dropped[kind] += 1
            return False
        self.sent += 1
        self.behind_since = None
        return True

    def _behind(self, kind: str) -> None:
        self.dropped[kind] += 1
        if self.behind_since is None:
            self.behind_since = self.now()

    def reports(self) -> list[tuple[str, Any]]:
        """What the doors process said since the last look (at most a few messages)."""
        out: list[tuple[str, Any]] = []
        for _ in range(REPORTS_PER_POLL):
            try:
                data = self.sock.recv(MAX_MESSAGE, socket.MSG_DONTWAIT)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                self.closed = True
                break
            if not data:
                self.closed = True
                break
            with contextlib.suppress(ValueError, UnicodeDecodeError):
                out.append(decode(data))
        return out

    def close(self) -> None:
        self.closed = True
        with contextlib.suppress(OSError):
            self.sock.close()


class Inbox:
    """The doors process's end: ``get`` waits for the robot's next message; ``report`` says
    what its doors do, without waiting (the robot reads it when it looks)."""

    def __init__(self, sock: socket.socket) -> None:
        self.sock = sock
        sock.setblocking(True)

    def get(self, timeout: float) -> tuple[str, Any] | None:
        """The next message, None if none came within ``timeout``; EOFError once the robot
        closed its end (it stopped, or died)."""
        ready, _, _ = select.select([self.sock], [], [], timeout)
        if not ready:
            return None
        try:
            data = self.sock.recv(MAX_MESSAGE)
        except OSError as exc:
            raise EOFError(f"the robot's channel: {exc}") from None
        if not data:
            raise EOFError("the robot closed its channel")
        try:
            return decode(data)
        except (ValueError, UnicodeDecodeError):
            return None

    def report(self, kind: str, body: Any) -> None:
        with contextlib.suppress(OSError):
            self.sock.send(encode(kind, body), socket.MSG_DONTWAIT)
