"""A door of HTTP on the service: an aiohttp application served on an event loop of its own
thread (in the doors process), within what a connection may cost. The dashboard and the
metrics endpoint are each one; the decision loop never waits for either.

What a connection may cost (``limits``): at most a share of the descriptor limit open at
once, ``PER_CLIENT`` of them from one address; its request head within ``HEAD_TIMEOUT_S``
and the whole request within ``REQUEST_TIMEOUT_S`` of connecting, one request per
connection — a stream a handler marks as such (``streaming``), which holds a bounded slot
of its own, alone lives on. A ``Host`` that is not a name of the robot, nor an address,
nor one of ``hosts`` is 421 (a page on another name that resolves here — DNS rebinding — is
not let in). An address whose requests are refused ``FLOOD_REFUSALS`` times within
``FLOOD_S`` (a flood without the token) has its next connections answered 503 unread until it
slows down: a flood costs the door an accept, not a request each, and a client of another
address — the operator's tablet — is served meanwhile. What it turns away is one line per
kind, rate-limited, never a traceback.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import ipaddress
import logging
import socket
import time
from typing import Any

from aiohttp import web

from maggie_hw.service.config import Address
from maggie_hw.service.doors.limits import RefusalFilter, Refusals
from maggie_hw.service.doors.loop_thread import LoopThread
from maggie_hw.service.doors.unix import bind_unix

MAX_BODY = 4096
HEAD_TIMEOUT_S = 10.0        # a connection's request head, from its connecting
REQUEST_TIMEOUT_S = 30.0     # its whole request (a stream excepted)
PER_CLIENT = 64              # connections from one address at once
FLOOD_REFUSALS = 20          # requests refused (4xx) from one address within FLOOD_S: a flood,
FLOOD_S = 1.0                # whose next connections are closed unread until it slows down
MAX_TRACKED = 4096           # addresses whose refusals are remembered
RETRY_AFTER_S = 5            # what a refused connection is told to wait
HEADERS = {
    "Content-Security-Policy": "default-src 'self'; img-src 'self' data:; frame-ancestors 'none'; "
                               "base-uri 'none'; form-action 'none'",
    "X-Content-Type-Options": "nosniff", "X-Frame-Options": "DENY",
    "Referrer-Policy": "no-referrer", "Cache-Control": "no-store",
    "Server": "maggied",         # not aiohttp's, which names its version and Python's
}
LOGGERS = ("aiohttp.server", "aiohttp.web", "asyncio")
CLIENT_FAULTS = {            # what aiohttp logs of a client's doing -> the kind said for it
    "BadHttpMessage": "a malformed request", "BadStatusLine": "a malformed request",
    "LineTooLong": "a malformed request", "InvalidURLError": "a malformed request",
    "ConnectionResetError": "a client that went away", "ClientConnectionResetError":
    "a client that went away", "Cannot write to closing transport": "a client that went away",
}


class WebDoor:
    """An aiohttp application (``add_routes``) served at ``address`` — TCP, or a Unix socket
    a proxy fronts — within ``max_connections``; ``what`` names it in its lines. Where the
    door is full, a new connection takes the place of the one that has waited the longest
    without sending a whole request head (an idle one): a crowd that connects and says
    nothing cannot keep out a client that asks at once (an operator, Prometheus)."""

    what = "web door"
    head_timeout_s: float | None = None      # its own deadline for a request head (None: HEAD_TIMEOUT_S)

    def __init__(self, address: Address, max_connections: int, hosts: tuple[str, ...] = (),
                 refusals: Refusals | None = None) -> None:
        self.address = address
        self.max_connections = max_connections
        self.hosts = {h.lower() for h in hosts}     # names besides the robot's own
        self.refusals = refusals or Refusals(self.what)
        self.url = ""                       # http://host:port/ once serving (the port bound)
        self.refused = 0
        self.connections: dict[asyncio.BaseTransport, _Connection] = {}
        self._per_peer: dict[str, int] = {}
        self._refusals_by_peer: dict[str, collections.deque[float]] = {}   # when each was last refused
        self._runner: web.AppRunner | None = None
        self._server: asyncio.Server | None = None
        self._thread = LoopThread(self.what)
        self._own_names = _own_names()
        self._filter: logging.Filter | None = None

    # -- what a door adds --------------------------------------------------------------------
    def add_routes(self, app: web.Application) -> None:
        raise NotImplementedError

    async def started(self) -> None:
        """On the door's loop, once it listens."""

    async def stopping(self) -> None:
        """On the door's loop, before it stops listening."""

    # -- serving, from the service's thread ----------------------------------------------
    def start_serving(self) -> None:
        self._thread.start(self._start, self._stop, f"{self.what} at {self.address}")

    def stop_serving(self) -> None:
        self._thread.stop()

    @property
    def _loop(self) -> asyncio.AbstractEventLoop | None:
        return self._thread.loop

    def listening(self) -> bool:
        """Whether the door still takes connections (its listening socket open and listening)."""
        server = self._server
        if server is None or not server.is_serving():
            return False
        try:
            return all(s.getsockopt(socket.SOL_SOCKET, socket.SO_ACCEPTCONN) for s in server.sockets)
        except OSError:
            return False

    def call_soon(self, callback: Any, *args: Any) -> None:
        """Run ``callback`` on the door's loop, from any thread (nothing if it is not serving)."""
        self._thread.call_soon(callback, *args)

    async def _start(self) -> None:
        app = web.Application(client_max_size=MAX_BODY, middlewares=[self._headers])
        self.add_routes(app)
        self._runner = web.AppRunner(app, access_log=None, shutdown_timeout=1.0)
        await self._runner.setup()
        loop = asyncio.get_running_loop()
        if self.address.unix is not None:
            sock = bind_unix(self.address.unix, socket.SOCK_STREAM, self.what)
            self._server = await loop.create_unix_server(self._protocol, sock=sock)
            self.url = f"unix:{self.address.unix}"
        else:
            self._server = await loop.create_server(self._protocol, self.address.host, self.address.port,
                                                    reuse_address=True)
            port = self._server.sockets[0].getsockname()[1] if self._server.sockets else self.address.port
            host = f"[{self.address.host}]" if ":" in self.address.host else self.address.host
            self.url = f"http://{host}:{port}/"
        await self.started()
        self._filter = RefusalFilter(self.refusals, CLIENT_FAULTS)
        for name in LOGGERS:
            logging.getLogger(name).addFilter(self._filter)

    async def _stop(self) -> None:
        await self.stopping()
        if self._server is not None:
            self._server.close()
        if self._runner is not None:
            await self._runner.cleanup()
        if self._filter is not None:
            for name in LOGGERS:
                logging.getLogger(name).removeFilter(self._filter)

    # -- connections: what each may cost -------------------------------------------------------
    def _protocol(self) -> asyncio.Protocol:
        assert self._runner is not None and self._runner.server is not None
        return _Connection(self, self._runner.server())

    def admit(self, conn: _Connection) -> str | None:
        """None if ``conn`` may be served (an idle one closed for it if need be), else why not."""
        if conn.peer and self.flooding(conn.peer):
            return f"a flood of refused requests: from {conn.peer}, {FLOOD_REFUSALS} in {FLOOD_S:g} s"
        if len(self.connections) >= self.max_connections and not self._evict(None):
            return f"a connection: {self.max_connections} already open"
        if conn.peer and self._per_peer.get(conn.peer, 0) >= PER_CLIENT and not self._evict(conn.peer):
            return f"a connection from {conn.peer}: {PER_CLIENT} already open from there"
        assert conn.transport is not None
        self.connections[conn.transport] = conn
        if conn.peer:
            self._per_peer[conn.peer] = self._per_peer.get(conn.peer, 0) + 1
        return None

    def _evict(self, peer: str | None) -> bool:
        """Close the connection (of ``peer``, or any) idle the longest — no whole request head
        yet — for a new one; False when every one is in a request."""
        idle = [c for c in self.connections.values()
                if c.head is not None and (peer is None or c.peer == peer)]
        if not idle:
            return False
        oldest = min(idle, key=lambda c: c.began)
        self.refusals.refuse("an idle connection", "closed for a new one: the door is full")
        self.release(oldest)
        if oldest.transport is not None:
            oldest.transport.abort()
        return True

    def release(self, conn: _Connection) -> None:
        if conn.transport is not None and self.connections.pop(conn.transport, None) is not None \
                and conn.peer:
            left = self._per_peer.get(conn.peer, 1) - 1
            if left > 0:
                self._per_peer[conn.peer] = left
            else:
                self._per_peer.pop(conn.peer, None)

    def streaming(self, request: web.Request) -> None:
        """``request`` is a stream that holds a bounded slot: no deadline for it."""
        conn = self.connections.get(request.transport) if request.transport else None
        if conn is not None:
            conn.streaming()

    # -- requests ------------------------------------------------------------------------------
    @web.middleware
    async def _headers(self, request: web.Request, handler: Any) -> web.StreamResponse:
        try:
            self._check_host(request)
            response = await handler(request)
        except web.HTTPException as exc:
            for k, v in HEADERS.items():
                exc.headers.setdefault(k, v)
            exc.force_close()
            if 400 <= exc.status < 500:
                self._refused_from(request)
            raise
        for k, v in HEADERS.items():
            response.headers.setdefault(k, v)
        response.force_close()                       # one request per connection
        return response

    def _refused_from(self, request: web.Request) -> None:
        """A request refused (4xx): an address refused ``FLOOD_REFUSALS`` times within
        ``FLOOD_S`` has its next connections closed unread until it stops (``admit``)."""
        conn = self.connections.get(request.transport) if request.transport else None
        if conn is None or not conn.peer:
            return
        now = time.monotonic()
        times = self._refusals_by_peer.setdefault(conn.peer, collections.deque(maxlen=FLOOD_REFUSALS))
        times.append(now)
        if len(self._refusals_by_peer) > MAX_TRACKED:         # bounded, whoever comes
            self._refusals_by_peer.pop(next(iter(self._refusals_by_peer)))

    def flooding(self, peer: str) -> bool:
        times = self._refusals_by_peer.get(peer)
        return times is not None and len(times) == FLOOD_REFUSALS and time.monotonic() - times[0] < FLOOD_S

    def _check_host(self, request: web.Request) -> None:
        _, sep, port = request.host.rpartition(":")
        if sep and "]" not in port and not (port.isascii() and port.isdigit()):
            self.refused += 1
            self.refusals.refuse("a malformed request", f"a Host whose port is not a number: "
                                 f"{request.host[:80]!r}")
            raise web.HTTPBadRequest(text="a Host whose port is not a number\n")
        name = _host_name(request.host)
        if name in self._own_names or name in self.hosts or _is_address(name):
            return
        if self.address.unix is None and name == self.address.host.lower():
            return
        self.refused += 1
        self.refusals.refuse("a request for another host", repr(request.host)[:80])
        raise web.HTTPMisdirectedRequest(text=f"this robot does not answer for {request.host!r} "
                                              f"(add it to the {self.what}'s hosts)\n")

    def scheme(self, request: web.Request) -> str:
        """http or https as the browser sees it: behind the proxy that fronts a Unix socket,
        the scheme it was reached by (X-Forwarded-Proto: TLS ends at the proxy)."""
        if self.address.unix is not None:
            return request.headers.get("X-Forwarded-Proto", request.scheme)
        return request.scheme


class _Connection(asyncio.Protocol):
    """One connection, in front of aiohttp's handler of it: admitted within the door's
    bounds or answered 503 and closed, cut off when its request is too slow to come."""

    def __init__(self, dashboard: WebDoor, inner: Any) -> None:
        self.dashboard, self.inner = dashboard, inner
        self.transport: asyncio.Transport | None = None
        self.peer = ""
        self.admitted = False
        self.head: bytes | None = b""    # the last bytes seen, until the request head is whole
        self.began = time.monotonic()
        self._timer: asyncio.TimerHandle | None = None

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        assert isinstance(transport, asyncio.Transport)
        self.transport = transport
        peer = transport.get_extra_info("peername")
        self.peer = peer[0] if isinstance(peer, tuple) and peer else ""
        why = self.dashboard.admit(self)
        if why is not None:
            self.dashboard.refusals.refuse(why.split(":")[0], why.split(": ", 1)[-1])
            transport.write(b"HTTP/1.1 503 Service Unavailable\r\nContent-Length: 0\r\n"
                            b"Retry-After: %d\r\nConnection: close\r\n\r\n" % RETRY_AFTER_S)
            transport.close()
            return
        self.admitted = True
        limit = self.dashboard.head_timeout_s or HEAD_TIMEOUT_S
        self._timer = asyncio.get_running_loop().call_later(limit, self._late, "request head", limit)
        self.inner.connection_made(transport)

    def data_received(self, data: bytes) -> None:
        if not self.admitted:
            return
        if self.head is not None:
            # the head's end is an empty line after its first line: empty lines before it
            # (allowed, and ignored) do not end it, nor buy the whole request's time
            seen = data if self.head else data.lstrip(b"\r\n")
            self.head = (self.head + seen)[-(len(seen) + 3):]
            if b"\r\n\r\n" in self.head or b"\n\n" in self.head:
                self.head = None
                self._rearm(self.began + REQUEST_TIMEOUT_S - time.monotonic(), "request",
                            REQUEST_TIMEOUT_S)
        self.inner.data_received(data)

    def streaming(self) -> None:
        if self._timer is not None:
            self._timer.cancel()
            self._timer = None

    def _rearm(self, delay: float, what: str, limit: float) -> None:
        if self._timer is not None:
            self._timer.cancel()
        self._timer = asyncio.get_running_loop().call_later(max(delay, 0.0), self._late, what, limit)

    def _late(self, what: str, limit: float) -> None:
        self.dashboard.refusals.refuse("a slow client", f"no whole {what} in {limit:.0f} s")
        if self.transport is not None:
            self.transport.abort()

    def eof_received(self) -> bool | None:
        return self.inner.eof_received() if self.admitted else None

    def connection_lost(self, exc: Exception | None) -> None:
        if self._timer is not None:
            self._timer.cancel()
        self.dashboard.release(self)
        if self.admitted:
            self.inner.connection_lost(exc)

    def pause_writing(self) -> None:
        if self.admitted:
            self.inner.pause_writing()

    def resume_writing(self) -> None:
        if self.admitted:
            self.inner.resume_writing()


def _own_names() -> set[str]:
    names = {"localhost", "localhost.localdomain", "ip6-localhost"}
    with contextlib.suppress(OSError):
        host = socket.gethostname().lower()
        names |= {host, f"{host}.local", socket.getfqdn().lower()}
    return names


def _host_name(host: str) -> str:
    """The name of a Host header, without its port (``[::1]:8321`` -> ``::1``)."""
    host = host.strip().lower()
    if host.startswith("["):
        return host[1:].split("]", 1)[0]
    return host.rsplit(":", 1)[0] if host.count(":") == 1 else host


def _is_address(name: str) -> bool:
    try:
        ipaddress.ip_address(name)
        return True
    except ValueError:
        return False
