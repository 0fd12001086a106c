"""The control socket: newline-delimited JSON requests and replies on a Unix socket.

Requests are ``{"cmd": "status"}``, ``{"cmd": "phase", "phase": "exploit"}``, ... — status,
pause, resume, phase, estop, release, qtable, save, load, dashboard. Every request gets exactly one reply
line, ``{"ok": true, ...}`` or ``{"ok": false, "error": "..."}``; a malformed request, an
unknown command or a client that vanishes mid-request never disturbs the service. The
socket file is created with mode 0660 in the runtime directory.

Whoever can reach the socket can only cost it bounded resources: at most ``MAX_CLIENTS``
connections at a time (the next waits in the backlog up to ``SLOT_WAIT_S`` for one to end,
then is told so and closed), a request line of at most
``MAX_REQUEST`` bytes (a longer one is rejected whole, never cut into pieces), a whole
request within ``REQUEST_TIMEOUT_S`` of its first byte (a client trickling bytes is cut
off), an idle connection closed after ``IDLE_TIMEOUT_S``. A socket another service still
serves is never taken over.
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import socket
import socketserver
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from maggie_hw.errors import MaggieError

COMMANDS = ("status", "pause", "resume", "phase", "estop", "release", "qtable", "save", "load",
            "dashboard")
MAX_REQUEST = 64 * 1024
MAX_FDS = 2                     # descriptors read with one chunk (a request uses one at most)
MAX_CLIENTS = 16
REQUEST_TIMEOUT_S = 10.0
IDLE_TIMEOUT_S = 10.0
SLOT_WAIT_S = 2.0
BACKLOG = 128
MAX_SOCKET_PATH = 107           # sun_path holds 108 bytes with the terminating NUL

Handler = Callable[[dict[str, Any]], dict[str, Any]]


class _RequestHandler(socketserver.BaseRequestHandler):
    def handle(self) -> None:
        server: ControlServer = self.server.control        # type: ignore[attr-defined]
        sock: socket.socket = self.request
        pending = b""
        fds: list[int] = []
        try:
            while True:
                try:
                    line, pending = _read_line(sock, pending, fds)
                except (TimeoutError, OSError):
                    return                                  # too slow, idle, or gone
                if line is None:
                    return                                  # client went away
                if line is _TOO_LONG:
                    reply = server.too_long()
                else:
                    reply = server.dispatch(line, fds[:1])
                    _close(fds)
                try:
                    sock.sendall((json.dumps(reply) + "\n").encode())
                except OSError:
                    return
                if line is _TOO_LONG:
                    return                                  # the rest of it is not a request
        finally:
            _close(fds)


def _close(fds: list[int]) -> None:
    """Close the descriptors a client passed (a request takes at most one; the rest are not
    kept), and forget them."""
    for fd in fds:
        with contextlib.suppress(OSError):
            os.close(fd)
    fds.clear()


_TOO_LONG = b"\0too long\0"


def _read_line(sock: socket.socket, pending: bytes, fds: list[int]) -> tuple[bytes | None, bytes]:
    """(next request line, what follows it); None when the client closed. An idle wait is
    bounded by IDLE_TIMEOUT_S, a request once begun by REQUEST_TIMEOUT_S in all. File
    descriptors the client passed (SCM_RIGHTS: ``load`` sends the file it opened) go to
    ``fds``."""
    deadline = None
    buf = bytearray(pending)
    while True:
        cut = buf.find(b"\n")
        if 0 <= cut <= MAX_REQUEST:
            return bytes(buf[:cut]), bytes(buf[cut + 1:])
        if len(buf) > MAX_REQUEST:
            return _TOO_LONG, b""
        if buf and deadline is None:
            deadline = time.monotonic() + REQUEST_TIMEOUT_S
        wait = IDLE_TIMEOUT_S if deadline is None else deadline - time.monotonic()
        if wait <= 0:
            raise TimeoutError("request not complete in time")
        sock.settimeout(wait)
        chunk, passed, _, _ = socket.recv_fds(sock, 65536, MAX_FDS)
        fds.extend(passed)
        if not chunk:
            return None, b""
        if not buf:
            deadline = time.monotonic() + REQUEST_TIMEOUT_S
        buf += chunk


class _Server(socketserver.ThreadingMixIn, socketserver.UnixStreamServer):
    daemon_threads = True
    allow_reuse_address = True
    request_queue_size = BACKLOG

    def __init__(self, path: str, control: ControlServer) -> None:
        self.control = control
        self.slots = threading.BoundedSemaphore(MAX_CLIENTS)
        super().__init__(path, _RequestHandler)

    def process_request(self, request: Any, client_address: Any) -> None:
        # While every slot is taken, the next connections wait in the listen backlog.
        if not self.slots.acquire(timeout=SLOT_WAIT_S):
            self.control.rejected += 1
            with contextlib.suppress(OSError):
                request.sendall((json.dumps({"ok": False, "error": f"too many clients ({MAX_CLIENTS} "
                                             "connected): try again"}) + "\n").encode())
            self.shutdown_request(request)
            return
        super().process_request(request, client_address)

    def process_request_thread(self, request: Any, client_address: Any) -> None:
        try:
            super().process_request_thread(request, client_address)
        finally:
            self.slots.release()


class ControlServer:
    def __init__(self, path: Path, handler: Handler) -> None:
        self.path = Path(path)
        self.handler = handler
        self.requests = 0
        self.errors = 0
        self.rejected = 0
        self._server: _Server | None = None
        self._thread: threading.Thread | None = None

    def start_serving(self) -> None:
        check_socket_path(self.path)
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise MaggieError(f"{self.path.parent}: cannot make the socket's directory: {exc}") from None
        if self.path.exists() or self.path.is_symlink():
            if not self.path.is_socket():
                raise MaggieError(f"{self.path}: exists and is not a socket; refusing to replace it")
            if socket_is_served(self.path):
                raise MaggieError(f"{self.path}: another maggied answers on this socket; "
                                  "refusing to take it over")
            self.path.unlink()                              # a stale socket of a previous run
        old = os.umask(0o117)
        try:
            self._server = _Server(str(self.path), self)
        except OSError as exc:
            raise MaggieError(f"{self.path}: cannot serve the control socket here: {exc}") from None
        finally:
            os.umask(old)
        os.chmod(self.path, 0o660)
        self._thread = threading.Thread(target=self._server.serve_forever, name="control",
                                        kwargs={"poll_interval": 0.1}, daemon=True)
        self._thread.start()

    def stop_serving(self) -> None:
        if self._server is not None:
            self._server.shutdown()
            self._server.server_close()
            self._server = None
        with contextlib.suppress(FileNotFoundError):
            self.path.unlink()

    def dispatch(self, line: bytes, fds: list[int] | None = None) -> dict[str, Any]:
        """The reply to one request line; ``fds``: a file the client passed with it (the
        handler reads it during the call; the descriptor is closed after)."""
        self.requests += 1
        try:
            request = json.loads(line)
        except (ValueError, UnicodeDecodeError) as exc:
            return self._error(f"malformed JSON: {exc}")
        except RecursionError:
            return self._error("malformed JSON: nested too deeply")
        if not isinstance(request, dict) or not isinstance(request.get("cmd"), str):
            return self._error('expected an object with a "cmd" string, e.g. {"cmd": "status"}')
        if request["cmd"] not in COMMANDS:
            return self._error(f"unknown command {request['cmd']!r} (commands: {', '.join(COMMANDS)})")
        request.pop("fd", None)         # only a descriptor passed on the socket is one
        if fds:
            request["fd"] = fds[0]
        try:
            return {"ok": True, **self.handler(request)}
        except MaggieError as exc:
            return self._error(str(exc))
        except Exception as exc:                            # never let a request kill the service
            return self._error(f"internal error: {type(exc).__name__}: {exc}")

    def too_long(self) -> dict[str, Any]:
        self.requests += 1
        return self._error(f"request longer than {MAX_REQUEST} bytes: rejected whole")

    def _error(self, message: str) -> dict[str, Any]:
        self.errors += 1
        return {"ok": False, "error": message}


def check_socket_path(path: Path) -> None:
    """A path a Unix socket can be bound at, or a MaggieError saying why not."""
    if len(os.fsencode(str(path))) > MAX_SOCKET_PATH:
        raise MaggieError(f"{path}: a Unix socket path may be at most {MAX_SOCKET_PATH} bytes "
                          f"(this one is {len(os.fsencode(str(path)))})")


def socket_is_served(path: Path) -> bool:
    """Whether something accepts connections on the Unix socket at ``path``."""
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
        s.settimeout(1.0)
        try:
            s.connect(str(path))
            return True
        except OSError:
            return False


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
