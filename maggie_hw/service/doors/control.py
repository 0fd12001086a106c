"""The control socket: newline-delimited JSON requests and replies on a Unix socket.

Requests are ``{"cmd": "status"}``, ``{"cmd": "phase", "phase": "exploit"}``, ... — status,
pause, resume, phase, estop, release, qtable, save, load, dashboard. Every request gets exactly one reply
line, ``{"ok": true, ...}`` or ``{"ok": false, "error": "..."}``; a malformed request, an
unknown command or a client that vanishes mid-request never disturbs the service. The
socket file is created with mode 0660 in the runtime directory.

The server is one thread on a selector (an event loop): an idle client costs a descriptor
and a few hundred bytes, not a thread, so it holds as many clients as its share of the
descriptor limit (``doors.budget``: 1322 at the unit's ``LimitNOFILE=4096``); the requests
themselves are answered by a few worker threads, so a slow one (a save) never stalls the
others' reading. Whoever can reach the socket can only cost it bounded resources: a
connection beyond the share takes the place of the client idle the longest (or, with every
one of them in a request, is told so and closed at once), a request line of at most
``MAX_REQUEST`` bytes (a longer one is rejected whole, never cut into pieces), a whole
request within ``REQUEST_TIMEOUT_S`` of its first byte (a client trickling bytes is cut
off), an idle connection closed after ``IDLE_TIMEOUT_S``, a reply the client does not read
within ``REQUEST_TIMEOUT_S`` dropped with its connection. A socket another service still
serves is never taken over.
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import queue
import selectors
import socket
import threading
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

from maggie_hw.errors import MaggieError
from maggie_hw.service.core.commands import COMMANDS
from maggie_hw.service.doors.limits import Refusals, budget
from maggie_hw.service.doors.unix import bind_unix, peer_of

MAX_REQUEST = 64 * 1024
MAX_FDS = 2                     # descriptors read with one chunk (a request uses one at most)
REQUEST_TIMEOUT_S = 10.0
IDLE_TIMEOUT_S = 10.0
BACKLOG = 128
WORKERS = 4                     # requests answered at once (a status takes a lock, a save writes)
POLL_S = 0.5                    # the loop looks at its deadlines at least this often
PAUSE_ACCEPT_S = 0.1            # out of descriptors: how long it stops accepting

Handler = Callable[[dict[str, Any]], dict[str, Any]]


class ControlServer:
    def __init__(self, path: Path, handler: Handler, max_clients: int | None = None,
                 refusals: Refusals | None = None) -> None:
        self.path = Path(path)
        self.handler = handler
        self.max_clients = budget().control if max_clients is None else max_clients
        self.refusals = refusals or Refusals("control socket")
        self.requests = 0
        self.errors = 0
        self.rejected = 0
        self._loop: _Loop | None = None

    @property
    def clients(self) -> int:
        return 0 if self._loop is None else len(self._loop.clients)

    @property
    def in_requests(self) -> int:
        """Clients in the middle of a request (part of it read, or being answered)."""
        loop = self._loop
        return 0 if loop is None else sum(1 for c in list(loop.clients) if c.busy or c.pending or c.out)

    def start_serving(self) -> None:
        listener = bind_unix(self.path, socket.SOCK_STREAM, "control socket")
        try:
            listener.listen(BACKLOG)
        except OSError as exc:
            listener.close()
            raise MaggieError(f"{self.path}: cannot serve the control socket here: {exc}") from None
        self._loop = _Loop(self, listener)
        self._loop.start()

    def stop_serving(self) -> None:
        if self._loop is not None:
            self._loop.stop()
            self._loop = None
        with contextlib.suppress(FileNotFoundError):
            self.path.unlink()

    def dispatch(self, line: bytes, fds: list[int] | None = None, peer: str = "") -> dict[str, Any]:
        """The reply to one request line; ``fds``: a file the client passed with it (the
        handler reads it during the call; the descriptor is closed after); ``peer``: who the
        kernel says the client is (its program, pid and uid), as the request's ``peer``."""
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
        request["peer"] = peer          # only the kernel's word is one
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


class _Client:
    """One connection: what it sent that is not yet a request, the descriptors it passed,
    the reply not yet written, and until when it may stay as it is."""

    def __init__(self, sock: socket.socket, now: float) -> None:
        self.sock = sock
        self.peer = peer_of(sock)
        self.pending = bytearray()
        self.fds: list[int] = []
        self.out = b""
        self.busy = False                   # a request of it is being answered
        self.last_request = False           # close once the reply is out
        self.deadline = now + IDLE_TIMEOUT_S

    def close(self) -> None:
        _close(self.fds)
        with contextlib.suppress(OSError):
            self.sock.close()


_LISTENER, _WAKE = object(), object()


class _Loop:
    """The control socket's event loop, on a thread of its own; answers on ``WORKERS``."""

    def __init__(self, server: ControlServer, listener: socket.socket) -> None:
        self.server, self.listener = server, listener
        self.listener.setblocking(False)
        self.selector = selectors.DefaultSelector()
        self.selector.register(listener, selectors.EVENT_READ, _LISTENER)
        self._wake_r, self._wake_w = socket.socketpair()
        self._wake_r.setblocking(False)
        self._wake_w.setblocking(False)
        self.selector.register(self._wake_r, selectors.EVENT_READ, _WAKE)
        self.clients: set[_Client] = set()
        self.answered: queue.SimpleQueue[tuple[_Client, dict[str, Any]]] = queue.SimpleQueue()
        self.workers = ThreadPoolExecutor(WORKERS, thread_name_prefix="control-request")
        self._accept_again_at: float | None = None
        self._stopping = False
        self._thread = threading.Thread(target=self._run, name="control", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stopping = True
        self._wake()
        self._thread.join(timeout=10)
        self.workers.shutdown(wait=False, cancel_futures=True)

    def _wake(self) -> None:
        with contextlib.suppress(OSError):
            self._wake_w.send(b"\0")

    def _run(self) -> None:
        try:
            while not self._stopping:
                now = time.monotonic()
                deadlines = [c.deadline for c in self.clients if not c.busy]
                if self._accept_again_at is not None:
                    deadlines.append(self._accept_again_at)
                wait = max(0.0, min([now + POLL_S, *deadlines]) - now)
                for key, events in self.selector.select(wait):
                    if key.data is _LISTENER:
                        self._accept()
                    elif key.data is _WAKE:
                        with contextlib.suppress(OSError):
                            self._wake_r.recv(4096)
                    elif events & selectors.EVENT_WRITE:
                        self._write(key.data)
                    else:
                        self._read(key.data)
                self._deliver()
                self._expire(time.monotonic())
        finally:
            for c in list(self.clients):
                self._drop(c)
            self.selector.close()
            self.listener.close()
            self._wake_r.close()
            self._wake_w.close()

    # -- connections ---------------------------------------------------------------------------
    def _accept(self) -> None:
        for _ in range(64):                             # a burst, then the others' turn
            try:
                sock, _ = self.listener.accept()
            except BlockingIOError:
                return
            except OSError as exc:
                if exc.errno in (errno.EMFILE, errno.ENFILE, errno.ENOBUFS, errno.ENOMEM):
                    # out of descriptors: stop listening for a moment rather than spin on it
                    self.server.refusals.refuse("connections", f"out of descriptors ({exc.strerror})")
                    self.selector.unregister(self.listener)
                    self._accept_again_at = time.monotonic() + PAUSE_ACCEPT_S
                return
            if len(self.clients) >= self.server.max_clients and not self._make_room():
                self.server.rejected += 1
                self.server.refusals.refuse("a connection", f"{self.server.max_clients} clients "
                                                            "already connected, none of them idle")
                with contextlib.suppress(OSError):
                    sock.setblocking(False)
                    sock.send((json.dumps({"ok": False, "error": f"too many clients "
                                           f"({self.server.max_clients} connected): try again"})
                               + "\n").encode())
                sock.close()
                continue
            sock.setblocking(False)
            client = _Client(sock, time.monotonic())
            self.clients.add(client)
            self.selector.register(sock, selectors.EVENT_READ, client)

    def _make_room(self) -> bool:
        """Drop the client idle the longest for a new one (a script that leaks connections
        cannot lock the console out); False when every client is in a request."""
        idle = [c for c in self.clients if not (c.busy or c.pending or c.out)]
        if not idle:
            return False
        oldest = min(idle, key=lambda c: c.deadline)
        self.server.refusals.refuse("an idle client", "dropped for a new one: "
                                    f"{self.server.max_clients} clients connected")
        self._drop(oldest)
        return True

    def _drop(self, c: _Client) -> None:
        if c in self.clients:
            self.clients.discard(c)
            with contextlib.suppress(KeyError, ValueError, OSError):
                self.selector.unregister(c.sock)
            c.close()

    def _expire(self, now: float) -> None:
        for c in [c for c in self.clients if not c.busy and c.deadline <= now]:
            self._drop(c)                               # too slow, idle, or not reading
        if self._accept_again_at is not None and now >= self._accept_again_at:
            self._accept_again_at = None
            self.selector.register(self.listener, selectors.EVENT_READ, _LISTENER)

    # -- requests ------------------------------------------------------------------------------
    def _read(self, c: _Client) -> None:
        try:
            chunk, passed, _, _ = socket.recv_fds(c.sock, 65536, MAX_FDS)
        except BlockingIOError:
            return
        except OSError:
            self._drop(c)
            return
        c.fds.extend(passed)
        if not chunk:
            self._drop(c)                               # the client went away
            return
        if not c.pending:
            c.deadline = time.monotonic() + REQUEST_TIMEOUT_S   # a request has begun
        c.pending += chunk
        self._next_request(c)

    def _next_request(self, c: _Client) -> None:
        """Hand the next whole line of ``c`` to a worker, or reject an overlong one."""
        cut = c.pending.find(b"\n")
        if 0 <= cut <= MAX_REQUEST:
            line = bytes(c.pending[:cut])
            del c.pending[:cut + 1]
            self._answer(c, line)
        elif len(c.pending) > MAX_REQUEST:
            c.pending.clear()
            c.last_request = True                       # the rest of it is not a request
            self._reply(c, self.server.too_long())

    def _answer(self, c: _Client, line: bytes) -> None:
        c.busy = True
        self.selector.unregister(c.sock)                # not read while it is answered
        fds, c.fds = c.fds[:1], c.fds[1:]
        _close(c.fds)

        def work() -> None:
            try:
                reply = self.server.dispatch(line, fds, c.peer)
            finally:
                _close(fds)
            self.answered.put((c, reply))
            self._wake()

        try:
            self.workers.submit(work)
        except RuntimeError:                            # shutting down
            self._drop(c)

    def _deliver(self) -> None:
        while True:
            try:
                c, reply = self.answered.get_nowait()
            except queue.Empty:
                return
            if c not in self.clients:
                continue
            c.busy = False
            self.selector.register(c.sock, selectors.EVENT_READ, c)
            self._reply(c, reply)

    def _reply(self, c: _Client, reply: dict[str, Any]) -> None:
        c.out += (json.dumps(reply) + "\n").encode()
        c.deadline = time.monotonic() + REQUEST_TIMEOUT_S
        self._write(c)

    def _write(self, c: _Client) -> None:
        try:
            sent = c.sock.send(c.out)
        except BlockingIOError:
            sent = 0
        except OSError:
            self._drop(c)
            return
        c.out = c.out[sent:]
        if c.out:
            self.selector.modify(c.sock, selectors.EVENT_WRITE, c)
            return
        if c.last_request:
            self._drop(c)
            return
        self.selector.modify(c.sock, selectors.EVENT_READ, c)
        c.deadline = time.monotonic() + (REQUEST_TIMEOUT_S if c.pending else IDLE_TIMEOUT_S)
        self._next_request(c)                           # a line it sent along with the last


def _close(fds: list[int]) -> None:
    """Close the descriptors a client passed (a request takes at most one; the rest are not
    kept), and forget them."""
    for fd in fds:
        with contextlib.suppress(OSError):
            os.close(fd)
    fds.clear()
