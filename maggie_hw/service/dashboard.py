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
the CSRF token or from another origin (403), a Host that is not this robot's (421: a name
that is not one of its own is how a DNS-rebinding page would reach it), a body over
``MAX_BODY`` bytes (413), more than ``MAX_VIEWERS`` live streams (503; the last slot is kept
for an operator). It never sends CORS headers: a page of another origin cannot read a reply.
Behind a reverse proxy (a Unix socket), the proxy passes the browser's Host and its scheme
(X-Forwarded-Proto), which the origin check compares with. ``load`` is the console's only
(it names a file on the robot PC). The session cookie is this dashboard's alone: cookies
are not bound to a port, so its name carries the port the browser reached (and the
``__Host-`` prefix behind TLS, which no other site on the host can set).

What a connection may cost — its share of the descriptors, its time, one request — is a
``web_door.WebDoor``'s; an event stream, which holds one of the bounded slots, alone lives
on. What it turns away is one line per kind, rate-limited, never a traceback.
One sampler pushes to every stream, so a viewer costs a queue, not a status of its own.
"""

from __future__ import annotations

import asyncio
import contextlib
import html
import json
import time
from collections import deque
from collections.abc import Callable
from importlib import resources
from typing import Any

from aiohttp import web

from maggie_hw.jsontext import strict_dumps
from maggie_hw.service.config import Address
from maggie_hw.service.doors import Refusals, budget
from maggie_hw.service.tokens import OPERATOR, VIEWER, Tokens
from maggie_hw.service.web_door import HEADERS, RETRY_AFTER_S, WebDoor
from maggie_hw.service.web_door import MAX_BODY as MAX_BODY  # the page's bodies' bound

COMMANDS = ("pause", "resume", "phase", "estop", "release", "save")
COOKIE = "maggie_dashboard"  # the cookie's name begins so; cookie_name() gives it whole
CSRF_HEADER = "X-CSRF-Token"
MAX_DEPTH = 32               # a command's body nests no deeper (its objects are flat)
MAX_VIEWERS = 32
PUSH_EVERY_S = 0.25          # the sampler's period, wall seconds
TRACE_SPAN_S = 3600.0        # Wb over the last robot hour
TRACE_POINTS = 720           # at most this many points in it (one per 5 robot seconds)
ALIVE_S = 2.0                # an "alive" event when nothing changed for this long: the page
                             # tells data that is still true from data that is stale
QUEUED = 8                   # messages a slow viewer may fall behind before it loses the oldest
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


class Dashboard(WebDoor):
    what = "dashboard"

    def __init__(self, address: Address, tokens: Tokens, dispatch: Dispatch, about: dict[str, Any],
                 max_viewers: int = MAX_VIEWERS, max_connections: int | None = None,
                 hosts: tuple[str, ...] = (), refusals: Refusals | None = None) -> None:
        super().__init__(address, budget().dashboard if max_connections is None else max_connections,
                         hosts, refusals)
        self.tokens, self.dispatch, self.about = tokens, dispatch, about
        self.max_viewers = max_viewers
        self.viewers = 0                    # live streams, either role's
        self._watching = 0                  # ... of them a viewer's
        self.trace = WellbeingTrace()
        self._queues: set[asyncio.Queue[str | None]] = set()
        self._last = ""
        self._fresh_at = 0.0                # when the sampler last had a status (monotonic)
        self._sampler: asyncio.Task[None] | None = None

    def add_routes(self, app: web.Application) -> None:
        app.router.add_get("/", self._page)
        app.router.add_get("/static/{name}", self._static)
        app.router.add_get("/favicon.ico", _no_content)
        app.router.add_get("/api/stream", self._stream)
        app.router.add_get("/api/status", self._status)
        app.router.add_post("/api/{cmd}", self._command)

    async def started(self) -> None:
        self._sampler = asyncio.get_running_loop().create_task(self._sample())

    async def stopping(self) -> None:
        if self._sampler is not None:
            self._sampler.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._sampler
        for q in list(self._queues):
            _offer(q, None)                          # each stream ends its response

    # -- the sampler: one status for every viewer ------------------------------------------
    async def _sample(self) -> None:
        while True:
            reply = self.dispatch(b'{"cmd": "status"}')
            status = reply.get("status") if reply.get("ok") else None
            if status is not None:
                self._fresh_at = time.monotonic()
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
    def cookie_name(self, request: web.Request) -> str:
        """``maggie_dashboard_PORT`` (the port the browser reached: cookies are the host's,
        not the port's), ``__Host-`` before it behind TLS."""
        _, _, port = request.host.rpartition(":")
        https = self.scheme(request) == "https"
        if not port.isdigit() or "]" in port:
            port = "443" if https else "80"
        return f"{'__Host-' if https else ''}{COOKIE}_{port}"

    def _token(self, request: web.Request) -> str | None:
        auth = request.headers.get("Authorization", "")
        if auth.startswith("Bearer "):
            return auth[7:].strip()
        return request.cookies.get(self.cookie_name(request))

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
            response.set_cookie(self.cookie_name(request), given, httponly=True, samesite="Strict",
                                path="/", secure=self.scheme(request) == "https")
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
        kept = 1 if self.max_viewers > 1 else 0        # one slot a viewer never takes
        if self.viewers >= self.max_viewers or (role == VIEWER and self._watching >= self.max_viewers - kept):
            self.refused += 1
            raise web.HTTPServiceUnavailable(
                text=f"{self.viewers} viewers already watch: try later\n",
                headers={"Retry-After": str(RETRY_AFTER_S)})
        self.streaming(request)                          # it holds a slot: no deadline
        q: asyncio.Queue[str | None] = asyncio.Queue(QUEUED)
        self.viewers += 1
        self._watching += role == VIEWER
        self._queues.add(q)
        response = web.StreamResponse(headers={"Content-Type": "text/event-stream",
                                               "X-Accel-Buffering": "no", **HEADERS})
        try:
            await response.prepare(request)
            first = {"role": role, "about": self.about, "trace": list(self.trace.points),
                     "status": json.loads(self._last)["status"] if self._last else None}
            await response.write(_event(strict_dumps(first)))
            while True:
                try:
                    message = await asyncio.wait_for(q.get(), ALIVE_S)
                except TimeoutError:
                    if time.monotonic() - self._fresh_at < 2 * ALIVE_S:    # nothing new, all true
                        await response.write(b"event: alive\ndata: {}\n\n")
                    else:                                   # a comment: the page sees it stale
                        await response.write(b": no status from the robot\n\n")
                    continue
                if message is None:
                    return response
                await response.write(_event(message))
        except ConnectionError:
            return response                                # the viewer went away: nothing to say
        finally:
            self._queues.discard(q)
            self.viewers -= 1
            self._watching -= role == VIEWER

    async def _command(self, request: web.Request) -> web.StreamResponse:
        role, token = self._role(request)
        cmd = request.match_info["cmd"]
        if cmd not in COMMANDS:
            raise web.HTTPNotFound(text=f"no command {cmd!r} here (commands: {', '.join(COMMANDS)})\n")
        if role != OPERATOR:
            raise web.HTTPForbidden(text="a viewer's token watches; the operator's commands\n")
        origin = request.headers.get("Origin")
        if origin is not None and origin != f"{self.scheme(request)}://{request.host}":
            raise web.HTTPForbidden(text=f"a command from another origin ({origin}) is refused\n")
        if request.headers.get("Sec-Fetch-Site", "same-origin") not in ("same-origin", "none"):
            raise web.HTTPForbidden(text="a command from another site is refused\n")
        if not self.tokens.csrf_holds(token, request.headers.get(CSRF_HEADER, "")):
            raise web.HTTPForbidden(text=f"a command needs the page's CSRF token ({CSRF_HEADER})\n")
        body: dict[str, Any] = {}
        if request.can_read_body:
            text = await request.text()
            if _depth(text) > MAX_DEPTH:
                raise web.HTTPBadRequest(text=f"malformed JSON: nested deeper than {MAX_DEPTH}\n")
            try:
                raw = json.loads(text)
            except ValueError as exc:
                raise web.HTTPBadRequest(text=f"malformed JSON: {exc}\n") from None
            if not isinstance(raw, dict):
                raise web.HTTPBadRequest(text="expected a JSON object\n")
            body = raw
        line = json.dumps({**body, "cmd": cmd}).encode()
        reply = await asyncio.get_running_loop().run_in_executor(None, self.dispatch, line)
        return _json(reply, status=200 if reply.get("ok") else 400)


def _depth(text: str) -> int:
    """How deep ``text``'s brackets nest (strings' own brackets counted too: an upper
    bound, which is all a limit needs)."""
    depth = deepest = 0
    for ch in text:
        if ch in "[{":
            depth += 1
            deepest = max(deepest, depth)
        elif ch in "]}":
            depth -= 1
    return deepest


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
