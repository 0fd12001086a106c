"""The Foxglove port as a client meets it: a bounded front of foxglove-sdk's own server.

foxglove-sdk speaks the protocol (``foxglove.sdk.v1``) and bounds each client's queue, but
it takes every connection offered: 4,300 plain TCP connections took every descriptor of the
service, and afterwards its port no longer listened. So the address configured for Foxglove
is this front's; the SDK's server listens on a loopback port of its own that only the front
uses, and every connection passes through the front's bounds:

- at most ``MAX_PER_PEER`` connections from one address and ``max_total`` in all (the rest
  closed at once);
- the WebSocket handshake's request head within ``HANDSHAKE_S`` of connecting, at most
  ``MAX_HEAD`` bytes;
- each message a client sends at most ``MAX_CLIENT_MESSAGE`` bytes (its frames are read, one
  header at a time, never buffered past that), at most ``MAX_CLIENT_RATE`` a second;
- what the server sends goes out as fast as the client reads it, and no faster: a client
  that does not read stops the front reading the server for it, and the SDK's own queue of
  that client (``BACKLOG`` messages) drops its oldest.

A connection beyond a bound is closed, and said as a refusal of its kind (``limits``). The
SDK's server is watched: when it stops taking connections, the front says so and has it
started again (``restart``), and the clients reconnect as the Foxglove app does.
"""

from __future__ import annotations

import asyncio
import contextlib
import socket
import time
from collections.abc import Callable, Coroutine
from typing import Any

from maggie_hw.service.config import Address
from maggie_hw.service.doors.limits import Refusals, budget
from maggie_hw.service.doors.loop_thread import LoopThread

MAX_PER_PEER = 16
HANDSHAKE_S = 5.0
MAX_HEAD = 8192
MAX_CLIENT_MESSAGE = 64 * 1024      # a subscribe naming every channel is a few KB
MAX_CLIENT_RATE = 200               # messages a second, averaged over a second
UPSTREAM_TIMEOUT_S = 5.0
CHUNK = 65536


class ClientFault(Exception):
    """A client went past a bound: its kind of refusal, and the detail."""

    def __init__(self, kind: str, detail: str = "") -> None:
        super().__init__(kind)
        self.kind, self.detail = kind, detail


class FoxgloveFront:
    """Serves ``address`` on an event loop of its own thread, passing each connection within
    its bounds to the server ``upstream()`` names (host, port); ``restart`` is called (from
    that thread) when the upstream server refuses a connection."""

    def __init__(self, address: Address, upstream: Callable[[], tuple[str, int]],
                 restart: Callable[[], None], refusals: Refusals | None = None,
                 max_total: int | None = None) -> None:
        self.address = address
        self.upstream, self.restart = upstream, restart
        self.refusals = refusals or Refusals("foxglove")
        self.max_total = budget().foxglove if max_total is None else max_total
        self.url = ""
        self.clients = 0
        self.restarts = 0
        self._per_peer: dict[str, int] = {}
        self._server: asyncio.Server | None = None
        self._thread = LoopThread("foxglove front")
        self._restart_lock = asyncio.Lock()

    # -- serving --------------------------------------------------------------------------------
    def start_serving(self) -> None:
        async def begin() -> None:
            self._server = await asyncio.start_server(self._client, self.address.host, self.address.port,
                                                      reuse_address=True, limit=CHUNK)

        async def end() -> None:
            if self._server is not None:
                self._server.close()
                await self._server.wait_closed()
        self._thread.start(begin, end, f"foxglove at {self.address}")
        assert self._server is not None
        port = self._server.sockets[0].getsockname()[1]
        self.url = f"ws://{self.address.host}:{port}"

    def stop_serving(self) -> None:
        self._thread.stop()

    def listening(self) -> bool:
        server = self._server
        return server is not None and server.is_serving() and all(
            s.getsockopt(socket.SOL_SOCKET, socket.SO_ACCEPTCONN) for s in server.sockets)

    # -- a connection ---------------------------------------------------------------------------
    async def _client(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        peer = writer.get_extra_info("peername")
        peer = peer[0] if isinstance(peer, tuple) and peer else ""
        if self.clients >= self.max_total or self._per_peer.get(peer, 0) >= MAX_PER_PEER:
            kind = "a connection" if self.clients >= self.max_total else "a connection from one address"
            self.refusals.refuse(kind, f"{self.max_total} open" if self.clients >= self.max_total
                                 else f"{MAX_PER_PEER} already open from {peer}")
            writer.transport.abort()
            return
        self.clients += 1
        self._per_peer[peer] = self._per_peer.get(peer, 0) + 1
        up_writer: asyncio.StreamWriter | None = None
        try:
            head = await self._head(reader)
            up_reader, up_writer = await self._connect()
            up_writer.write(head)
            await up_writer.drain()
            await _first_done(self._to_server(reader, up_writer), _copy(up_reader, writer))
        except ClientFault as fault:
            self.refusals.refuse(fault.kind, fault.detail)
        except (ConnectionError, asyncio.IncompleteReadError, OSError, TimeoutError):
            pass                                        # a client gone, a server gone: nothing to say
        finally:
            self.clients -= 1
            left = self._per_peer.get(peer, 1) - 1
            if left > 0:
                self._per_peer[peer] = left
            else:
                self._per_peer.pop(peer, None)
            for w in (writer, up_writer):
                if w is not None:
                    w.transport.abort()

    async def _head(self, reader: asyncio.StreamReader) -> bytes:
        """The handshake's request head, within its time and size."""
        try:
            head = await asyncio.wait_for(reader.readuntil(b"\r\n\r\n"), HANDSHAKE_S)
        except TimeoutError:
            raise ClientFault("a slow client", f"no handshake in {HANDSHAKE_S:.0f} s") from None
        except asyncio.LimitOverrunError:
            raise ClientFault("a malformed request", f"a handshake over {MAX_HEAD} bytes") from None
        if len(head) > MAX_HEAD:
            raise ClientFault("a malformed request", f"a handshake over {MAX_HEAD} bytes")
        if not head.startswith(b"GET "):
            raise ClientFault("a malformed request", "not a WebSocket handshake")
        return head

    async def _connect(self) -> tuple[asyncio.StreamReader, asyncio.StreamWriter]:
        host, port = self.upstream()
        try:
            return await asyncio.wait_for(asyncio.open_connection(host, port, limit=CHUNK),
                                          UPSTREAM_TIMEOUT_S)
        except (ConnectionRefusedError, TimeoutError, OSError) as exc:
            await self._restart_upstream(exc)
            raise ConnectionError("the server behind the front is not there") from None

    async def _restart_upstream(self, exc: BaseException) -> None:
        """The server behind refused a connection: started again, once for every client that
        met it refusing (the first one in restarts it, the others find it back)."""
        async with self._restart_lock:
            with contextlib.suppress(OSError, TimeoutError):
                _, w = await asyncio.wait_for(asyncio.open_connection(*self.upstream()), UPSTREAM_TIMEOUT_S)
                w.transport.abort()
                return                                  # back already
            self.refusals.write(f"maggied: foxglove: its server stopped taking connections ({exc}); "
                                "started again")
            await asyncio.get_running_loop().run_in_executor(None, self.restart)
            self.restarts += 1

    async def _to_server(self, reader: asyncio.StreamReader, up: asyncio.StreamWriter) -> None:
        """A client's WebSocket frames, passed on whole, each message within its bounds."""
        message = 0                                     # bytes of the message being sent
        window, sent = time.monotonic(), 0
        while True:
            head = await reader.readexactly(2)
            fin, opcode, length = head[0] & 0x80, head[0] & 0x0F, head[1] & 0x7F
            ext = b""
            if length == 126:
                ext = await reader.readexactly(2)
                length = int.from_bytes(ext, "big")
            elif length == 127:
                ext = await reader.readexactly(8)
                length = int.from_bytes(ext, "big")
            mask = await reader.readexactly(4) if head[1] & 0x80 else b""
            if opcode < 8:                              # a data frame: part of a message
                message = length if opcode else message + length
            if length > MAX_CLIENT_MESSAGE or message > MAX_CLIENT_MESSAGE:
                raise ClientFault("a client message over the bound",
                                  f"over {MAX_CLIENT_MESSAGE} bytes: connection closed")
            up.write(head + ext + mask + await reader.readexactly(length))
            await up.drain()
            if fin and opcode < 8:
                now = time.monotonic()
                if now - window >= 1.0:
                    window, sent = now, 0
                sent += 1
                if sent > MAX_CLIENT_RATE:
                    raise ClientFault("a client sending too fast",
                                      f"over {MAX_CLIENT_RATE} messages a second: connection closed")


async def _copy(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
    """The server's bytes to the client, no faster than the client reads them."""
    while chunk := await reader.read(CHUNK):
        writer.write(chunk)
        await writer.drain()


async def _first_done(*aws: Coroutine[Any, Any, None]) -> None:
    """Run both directions until either ends (its error, if any, raised); cancel the other."""
    tasks = [asyncio.ensure_future(a) for a in aws]
    try:
        done, _ = await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
        for task in done:
            task.result()
    finally:
        for task in tasks:
            task.cancel()
        for task in tasks:
            with contextlib.suppress(BaseException):
                await task
