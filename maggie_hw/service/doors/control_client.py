"""The control socket's other end: one request, its reply (the console, the doors process,
the benches and tests). A line of JSON out, a line back; a descriptor may go with it
(SCM_RIGHTS), for the service to read a file the caller could open."""

from __future__ import annotations

import errno
import json
import socket
import time
from pathlib import Path
from typing import Any

from maggie_hw.errors import MaggieError


def request(path: str | Path, payload: dict[str, Any], timeout: float = 5.0,
            fd: int | None = None) -> dict[str, Any]:
    """One request to a control socket; the reply (raises MaggieError if unreachable). ``fd``:
    an open file passed with it (SCM_RIGHTS), for the service to read.

    A connection refused for a full backlog (EAGAIN) is tried again until ``timeout``."""
    deadline = time.monotonic() + timeout
    delay = 0.01
    while True:
        try:
            return _request_once(path, payload, max(deadline - time.monotonic(), 0.1), fd)
        except OSError as exc:
            if exc.errno not in (errno.EAGAIN, errno.EWOULDBLOCK) or time.monotonic() + delay > deadline:
                raise MaggieError(f"cannot reach maggied at {path}: {exc}") from None
            time.sleep(delay)
            delay = min(delay * 2, 0.2)


def read_reply(s: socket.socket) -> bytes:
    """One reply line from ``s`` (b"" if the other side closed without one)."""
    data = b""
    while not data.endswith(b"\n"):
        chunk = s.recv(65536)
        if not chunk:
            break
        data += chunk
    return data


def _request_once(path: str | Path, payload: dict[str, Any], timeout: float,
                  fd: int | None = None) -> dict[str, Any]:
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
        s.settimeout(timeout)
        s.connect(str(path))
        line = (json.dumps(payload) + "\n").encode()
        if fd is None:
            s.sendall(line)
        else:
            sent = socket.send_fds(s, [line], [fd])          # the descriptor goes with the first bytes
            if sent < len(line):
                s.sendall(line[sent:])
        data = read_reply(s)
    try:
        reply = json.loads(data)
    except ValueError:
        raise MaggieError(f"{path}: unreadable reply {data[:80]!r}") from None
    if not isinstance(reply, dict):
        raise MaggieError(f"{path}: unreadable reply {data[:80]!r}")
    return reply
