"""The operator's dashboard: a page maggied serves, kept live by server-sent events.

It is built on aiohttp (asyncio's HTTP server and client, with Unix-socket sites, streamed
responses and request-size limits of its own), run on an event loop in a thread of its own:
the decision loop never waits for a browser. It is a second door to the control socket's
dispatcher, not a second service: every command goes through ``dispatch`` exactly as a
console's line does, and the status it shows is the one ``maggie console status`` gets.

    GET  /?token=T          sets the session cookie (HttpOnly, SameSite=Strict), then the page
    GET  /                  the page, for a session cookie of either role
    GET  /api/stream        server-sent events: the status and the Wb trace, pushed
    GET  /api/status        the status once (as ``maggie console status --json``)
    POST /api/<command>     pause, resume, phase ({"phase": "exploit"}), estop, release, save:
                            the operator's token and the page's CSRF token (X-CSRF-Token) only

What it refuses: no token or a wrong one (401), a viewer's command (403), a command without
the CSRF token or from another origin (403), a body over ``MAX_BODY`` bytes (413), more than
``MAX_VIEWERS`` live streams (503). It never sends CORS headers: a page of another origin
cannot read a reply. Behind a reverse proxy (a Unix socket), the proxy passes the browser's
Host and its scheme (X-Forwarded-Proto), which the origin check compares with.
``load`` is the console's only (it names a file on the robot PC).
One sampler pushes to every stream, so a viewer costs a queue, not a status of its own.
"""

from __future__ import annotations

import asyncio
import contextlib
import html
import json
import threading
from collections import deque
from collections.abc import Callable
from importlib import resources
from typing import Any

from aiohttp import web

from maggie_hw.errors import MaggieError
from maggie_hw.jsontext import strict_dumps
from maggie_hw.service.config import Address
from maggie_hw.service.control import socket_is_served
from maggie_hw.service.tokens import OPERATOR, Tokens

COMMANDS = ("pause", "resume", "phase", "estop", "release", "save")
COOKIE = "maggie_dashboard"
CSRF_HEADER = "X-CSRF-Token"
MAX_BODY = 4096
MAX_VIEWERS = 32
PUSH_EVERY_S = 0.25          # the sampler's period, wall seconds
TRACE_SPAN_S = 3600.0        # Wb over the last robot hour
TRACE_POINTS = 720           # at most this many points in it (one per 5 robot seconds)
KEEPALIVE_S = 15.0           # a comment line when nothing changed for this long
QUEUED = 8                   # messages a slow viewer may fall behind before it loses the oldest
HEADERS = {
    "Content-Security-Policy": "default-src 'self'; img-src 'self' data:; frame-ancestors 'none'; "
                               "base-uri 'none'; form-action 'none'",
    "X-Content-Type-Options": "nosniff", "X-Frame-Options": "DENY",
    "Referrer-Policy": "no-referrer", "Cache-Control": "no-store",
}
STATIC = {"dashboard.js": "text/javascript", "dashboard.css": "text/css"}

Dispatch = Callable[[bytes], dict[str, Any]]


class WellbeingTrace:
    """(robot seconds, Wb) over the last ``TRACE_SPAN_S``, at most one point per
    ``TRACE_SPAN_S / TRACE_POINTS`` robot seconds."""

    def __init__(self) -> None:
        self.points: deque[tuple[float, float]] = deque()

    def add(self, robot_s: float, wb: float) -> bool:
        if self.points and robot_s < self.points[-1][0]:
            self.points.clear()                     # a state started afresh under the page
        elif self.points and robot_s - self.points[-1][0] < TRACE_SPAN_S / TRACE_POINTS:
            return False
        self.points.append((robot_s, wb))
        while self.points[0][0] < robot_s - TRACE_SPAN_S:
            self.points.popleft()
        return True


class Dashboard:
    def __init__(self, address: Address, tokens: Tokens, dispatch: Dispatch, about: dict[str, Any],
                 max_viewers: int = MAX_VIEWERS) -> None:
        self.address, self.tokens, self.dispatch, self.about = address, tokens, dispatch, about
        self.max_viewers = max_viewers
        self.url = ""                       # http://host:port/ once serving (the port bound)
        self.viewers = 0
        self.refused = 0
        self.trace = WellbeingTrace()
        self._queues: set[asyncio.Queue[str | None]] = set()
        self._last = ""
        self._loop: asyncio.AbstractEventLoop | None = None
        self._runner: web.AppRunner | None = None
        self._thread: threading.Thread | None = None
        self._sampler: asyncio.Task[None] | None = None

    # -- serving, from the service's thread ----------------------------------------------
    def start_serving(self) -> None:
        started = threading.Event()
        failure: list[BaseException] = []

        def serve() -> None:
            loop = self._loop = asyncio.new_event_loop()
            try:
                loop.run_until_complete(self._start())
            except BaseException as exc:            # reported to the caller, who says why
                failure.append(exc)
                started.set()
                loop.close()
                return
            started.set()
            loop.run_forever()
            loop.run_until_complete(self._stop())
            loop.close()

        self._thread = threading.Thread(target=serve, name="dashboard", daemon=True)
        self._thread.start()
        started.wait()
        if failure:
            exc = failure[0]
            why = exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)
            raise MaggieError(f"dashboard at {self.address}: cannot listen there: {why}") from None

    def stop_serving(self) -> None:
        if self._loop is not None and self._thread is not None and self._thread.is_alive():
            self._loop.call_soon_threadsafe(self._loop.stop)
            self._thread.join(timeout=10)

    async def _start(self) -> None:
        app = web.Application(client_max_size=MAX_BODY, middlewares=[self._headers])
        app.router.add_get("/", self._page)
        app.router.add_get("/static/{name}", self._static)
        app.router.add_get("/favicon.ico", _no_content)
        app.router.add_get("/api/stream", self._stream)
        app.router.add_get("/api/status", self._status)
        app.router.add_post("/api/{cmd}", self._command)
        self._runner = web.AppRunner(app, access_log=None, shutdown_timeout=1.0)
        await self._runner.setup()
        site: web.BaseSite
        if self.address.unix is not None:
            if self.address.unix.is_socket():
                if socket_is_served(self.address.unix):
                    raise MaggieError("another service answers on this socket")
                self.address.unix.unlink()          # a stale socket of a previous life
            site = web.UnixSite(self._runner, str(self.address.unix))
            await site.start()
            self.address.unix.chmod(0o660)
            self.url = f"unix:{self.address.unix}"
        else:
            site = web.TCPSite(self._runner, self.address.host, self.address.port)
            await site.start()
            server = getattr(site, "_server", None)
            port = server.sockets[0].getsockname()[1] if server and server.sockets else self.address.port
            host = f"[{self.address.host}]" if ":" in self.address.host else self.address.host
            self.url = f"http://{host}:{port}/"
        self._sampler = asyncio.get_running_loop().create_task(self._sample())

    async def _stop(self) -> None:
        if self._sampler is not None:
            self._sampler.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._sampler
        for q in list(self._queues):
            _offer(q, None)                          # each stream ends its response
        if self._runner is not None:
            await self._runner.cleanup()

    # -- the sampler: one status for every viewer ------------------------------------------
    async def _sample(self) -> None:
        while True:
            reply = self.dispatch(b'{"cmd": "status"}')
            status = reply.get("status") if reply.get("ok") else None
            if status is not None:
                point = None
                if isinstance(status.get("robot_s"), float | int) and status.get("wellbeing") is not None:
                    t, wb = float(status["robot_s"]), float(status["wellbeing"])
                    point = [t, wb] if self.trace.add(t, wb) else None
                message = strict_dumps({"status": status, "trace": [point] if point else []})
                if message != self._last:
                    self._last = message
                    for q in self._queues:
                        _offer(q, message)
            await asyncio.sleep(PUSH_EVERY_S)

    # -- requests ----------------------------------------------------------------------------
    @web.middleware
    async def _headers(self, request: web.Request, handler: Any) -> web.StreamResponse:
        try:
            response = await handler(request)
        except web.HTTPException as exc:
            for k, v in HEADERS.items():
                exc.headers.setdefault(k, v)
            raise
        for k, v in HEADERS.items():
            response.headers.setdefault(k, v)
        return response

    def _scheme(self, request: web.Request) -> str:
        """http or https as the browser sees it: behind the proxy that fronts a Unix socket,
        the scheme it was reached by (X-Forwarded-Proto: TLS ends at the proxy)."""
        if self.address.unix is not None:
            return request.headers.get("X-Forwarded-Proto", request.scheme)
        return request.scheme

    def _token(self, request: web.Request) -> str | None:
        auth = request.headers.get("Authorization", "")
        if auth.startswith("Bearer "):
            return auth[7:].strip()
        return request.cookies.get(COOKIE)

    def _role(self, request: web.Request) -> tuple[str, str]:
        """(role, token) of the request, or 401."""
        token = self._token(request)
        role = self.tokens.role(token)
        if role is None or token is None:
            self.refused += 1
            raise web.HTTPUnauthorized(text="this dashboard needs its token: `maggie console "
                                            "dashboard-url` prints its address with one\n")
        return role, token

    async def _page(self, request: web.Request) -> web.StreamResponse:
        given = request.query.get("token")
        if given is not None:
            if self.tokens.role(given) is None:
                self.refused += 1
                raise web.HTTPUnauthorized(text="this token is not the dashboard's: `maggie console "
                                                "dashboard-url` prints the address with the right one\n")
            # the token leaves the address bar (and the history) for a cookie scripts cannot read
            response = web.Response(status=303, headers={"Location": "/"})
            response.set_cookie(COOKIE, given, httponly=True, samesite="Strict", path="/",
                                secure=self._scheme(request) == "https")
            return response
        role, token = self._role(request)
        page = resources.files("maggie_hw.service").joinpath("static/dashboard.html").read_text()
        page = page.replace("{{csrf}}", self.tokens.csrf(token) if role == OPERATOR else "")
        page = page.replace("{{role}}", role).replace("{{title}}", html.escape(
            f"Maggie — {self.about.get('scenario', '')}"))
        return web.Response(text=page, content_type="text/html")

    async def _static(self, request: web.Request) -> web.StreamResponse:
        self._role(request)
        name = request.match_info["name"]
        if name not in STATIC:
            raise web.HTTPNotFound()
        text = resources.files("maggie_hw.service").joinpath(f"static/{name}").read_text()
        return web.Response(text=text, content_type=STATIC[name])

    async def _status(self, request: web.Request) -> web.StreamResponse:
        self._role(request)
        return _json(self.dispatch(b'{"cmd": "status"}'))

    async def _stream(self, request: web.Request) -> web.StreamResponse:
        role, _ = self._role(request)
        if self.viewers >= self.max_viewers:
            self.refused += 1
            raise web.HTTPServiceUnavailable(text=f"{self.max_viewers} viewers already watch: try later\n")
        q: asyncio.Queue[str | None] = asyncio.Queue(QUEUED)
        self.viewers += 1
        self._queues.add(q)
        try:
            response = web.StreamResponse(headers={"Content-Type": "text/event-stream",
                                                   "X-Accel-Buffering": "no", **HEADERS})
            await response.prepare(request)
            first = {"role": role, "about": self.about, "trace": list(self.trace.points),
                     "status": json.loads(self._last)["status"] if self._last else None}
            await response.write(_event(strict_dumps(first)))
            while True:
                try:
                    message = await asyncio.wait_for(q.get(), KEEPALIVE_S)
                except TimeoutError:
                    await response.write(b": nothing new\n\n")   # a comment: proxies keep the line
                    continue
                if message is None:
                    return response
                await response.write(_event(message))
        finally:
            self._queues.discard(q)
            self.viewers -= 1

    async def _command(self, request: web.Request) -> web.StreamResponse:
        role, token = self._role(request)
        cmd = request.match_info["cmd"]
        if cmd not in COMMANDS:
            raise web.HTTPNotFound(text=f"no command {cmd!r} here (commands: {', '.join(COMMANDS)})\n")
        if role != OPERATOR:
            raise web.HTTPForbidden(text="a viewer's token watches; the operator's commands\n")
        origin = request.headers.get("Origin")
        if origin is not None and origin != f"{self._scheme(request)}://{request.host}":
            raise web.HTTPForbidden(text=f"a command from another origin ({origin}) is refused\n")
        if request.headers.get("Sec-Fetch-Site", "same-origin") not in ("same-origin", "none"):
            raise web.HTTPForbidden(text="a command from another site is refused\n")
        if not self.tokens.csrf_holds(token, request.headers.get(CSRF_HEADER, "")):
            raise web.HTTPForbidden(text=f"a command needs the page's CSRF token ({CSRF_HEADER})\n")
        body: dict[str, Any] = {}
        if request.can_read_body:
            try:
                raw = await request.json()
            except ValueError as exc:
                raise web.HTTPBadRequest(text=f"malformed JSON: {exc}\n") from None
            if not isinstance(raw, dict):
                raise web.HTTPBadRequest(text="expected a JSON object\n")
            body = raw
        line = json.dumps({**body, "cmd": cmd}).encode()
        reply = await asyncio.get_running_loop().run_in_executor(None, self.dispatch, line)
        return _json(reply, status=200 if reply.get("ok") else 400)


async def _no_content(request: web.Request) -> web.Response:
    return web.Response(status=204)


def _json(obj: dict[str, Any], status: int = 200) -> web.Response:
    return web.Response(text=strict_dumps(obj), status=status,
                        content_type="application/json")


def _event(data: str) -> bytes:
    return f"data: {data}\n\n".encode()


def _offer(q: asyncio.Queue[str | None], message: str | None) -> None:
    """Put without waiting: a viewer that fell behind loses its oldest message."""
    if q.full():
        with contextlib.suppress(asyncio.QueueEmpty):
            q.get_nowait()
    q.put_nowait(message)
