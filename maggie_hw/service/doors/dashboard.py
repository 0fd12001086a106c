"""The operator's dashboard: a page the doors process serves, kept live by server-sent events.

It is built on aiohttp (asyncio's HTTP server and client, with Unix-socket sites, streamed
responses and request-size limits of its own), in the doors process, never the robot's. What
it shows is what the robot last published on its channel (``robot_view``), which is the
status ``maggie console status`` gets; every command it takes goes to the robot as an
operator's does — on the control socket, with the caller's role — and its E-STOP straight to
the e-stop's datagram socket.

    GET  /                  the page: with a credential (the cookie, on a reload) the page and
                            its credential; without, 401 and the page signing in from its
                            address's fragment (``#token=T``, which no server ever receives)
    POST /api/session       the credential as ``Authorization: Bearer``: the cookie for a reload
                            (HttpOnly, SameSite=Strict), the role and the CSRF token
    GET  /api/stream        server-sent events: the status and the Wb trace, pushed
    GET  /api/status        the status once (as ``maggie console status --json``)
    POST /api/<command>     pause, resume, phase ({"phase": "exploit"}), estop, release, save:
                            the operator's token and the page's CSRF token (X-CSRF-Token) only
    GET  /static/<file>     the page's script and style (nothing secret in them)

No token is ever in an address a server sees: a query string is logged by every proxy
(``?token=`` is refused, with the fragment named). The page keeps its credential in memory
and sends it as ``Authorization: Bearer`` with every request, its stream included: a cookie
a page on another port of the robot sets (cookies are the host's, not the port's) cannot
turn its E-STOP off. The cookie's name carries the port the browser reached (and the
``__Host-`` prefix behind TLS, which no other site on the host can set).

What it refuses: no token or a wrong one (401), a viewer's command (403), a command without
the CSRF token or from another origin (403), a Host that is not this robot's (421: a name
that is not one of its own is how a DNS-rebinding page would reach it), a body over
``MAX_BODY`` bytes (413), a body that is not UTF-8 JSON (400), more than ``MAX_VIEWERS``
live streams (503; the last slot is kept for an operator). It never sends CORS headers: a
page of another origin cannot read a reply. Behind a reverse proxy (a Unix socket), the
proxy passes the browser's Host and its scheme (X-Forwarded-Proto), which the origin check
compares with. ``load`` is the console's only (it names a file on the robot PC).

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
from importlib import resources
from typing import Any

from aiohttp import web

from maggie_hw.jsontext import strict_dumps
from maggie_hw.service.config import Address
from maggie_hw.service.core.commands import DASHBOARD_COMMANDS
from maggie_hw.service.doors.limits import Refusals, budget
from maggie_hw.service.doors.robot_view import RobotSide
from maggie_hw.service.doors.tokens import OPERATOR, VIEWER, Tokens, bearer
from maggie_hw.service.doors.web_door import HEADERS, RETRY_AFTER_S, WebDoor
from maggie_hw.service.doors.web_door import MAX_BODY as MAX_BODY  # the page's bodies' bound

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
CHARSETS = ("utf-8", "utf8")     # what a command's body may be written in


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
    """The operator's page of one robot: its tokens, what it shows of the robot (``robot``)
    and how many may watch it at once (``max_viewers``)."""

    what = "dashboard"

    def __init__(self, address: Address, tokens: Tokens, robot: RobotSide, about: dict[str, Any],
                 max_viewers: int = MAX_VIEWERS, max_connections: int | None = None,
                 hosts: tuple[str, ...] = (), refusals: Refusals | None = None) -> None:
        super().__init__(address, budget().dashboard if max_connections is None else max_connections,
                         hosts, refusals)
        self.tokens, self.robot, self.about = tokens, robot, about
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
        app.router.add_post("/api/session", self._session)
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
            status = self.robot.status()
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
        if not (port.isascii() and port.isdigit()) or "]" in port:
            port = "443" if https else "80"
        return f"{'__Host-' if https else ''}{COOKIE}_{port}"

    def _token(self, request: web.Request) -> str | None:
        """The page's credential (its header), else the cookie (a reload)."""
        given = bearer(request.headers.get("Authorization", ""))
        return given if given is not None else request.cookies.get(self.cookie_name(request))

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
        if "token" in request.query:
            self.refused += 1
            self.refusals.refuse("a token in a query string", "a proxy would log it")
            raise web.HTTPBadRequest(text="a token never goes in the query string (a proxy logs it): "
                                          "open the address `maggie console dashboard-url` prints, "
                                          "with the token after #\n")
        token = self._token(request) or ""
        role = self.tokens.role(token) or ""
        page = resources.files("maggie_hw.service.doors").joinpath("static/dashboard.html").read_text()
        page = page.replace("{{csrf}}", self.tokens.csrf(token) if role == OPERATOR else "")
        page = page.replace("{{credential}}", token if role else "")
        page = page.replace("{{role}}", role).replace("{{title}}", html.escape(
            f"Maggie — {self.about.get('scenario', '')}"))
        if not role:                         # the page that signs in from its fragment
            self.refused += 1
        return web.Response(text=page, content_type="text/html", status=200 if role else 401)

    async def _session(self, request: web.Request) -> web.StreamResponse:
        """The page signing in with the token of its address's fragment (in a header): the
        cookie that lets a reload in, and what the page needs to command."""
        self._same_origin(request)
        role, token = self._role(request)
        response = _json({"ok": True, "role": role, "csrf": self.tokens.csrf(token) if role == OPERATOR
                          else ""})
        response.set_cookie(self.cookie_name(request), token, httponly=True, samesite="Strict",
                            path="/", secure=self.scheme(request) == "https")
        return response

    async def _static(self, request: web.Request) -> web.StreamResponse:
        name = request.match_info["name"]
        if name not in STATIC:
            raise web.HTTPNotFound()
        text = resources.files("maggie_hw.service.doors").joinpath(f"static/{name}").read_text()
        return web.Response(text=text, content_type=STATIC[name])

    async def _status(self, request: web.Request) -> web.StreamResponse:
        self._role(request)
        status = self.robot.status()
        if status is None:
            raise web.HTTPServiceUnavailable(text="the robot has published no status yet: it is "
                                                  "starting\n", headers={"Retry-After": str(RETRY_AFTER_S)})
        return _json({"ok": True, "status": status})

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

    def _same_origin(self, request: web.Request) -> None:
        origin = request.headers.get("Origin")
        if origin is not None and origin != f"{self.scheme(request)}://{request.host}":
            raise web.HTTPForbidden(text=f"a command from another origin ({origin}) is refused\n")
        if request.headers.get("Sec-Fetch-Site", "same-origin") not in ("same-origin", "none"):
            raise web.HTTPForbidden(text="a command from another site is refused\n")

    async def _command(self, request: web.Request) -> web.StreamResponse:
        role, token = self._role(request)
        cmd = request.match_info["cmd"]
        if cmd not in DASHBOARD_COMMANDS:
            raise web.HTTPNotFound(
                text=f"no command {cmd!r} here (commands: {', '.join(DASHBOARD_COMMANDS)})\n")
        if role != OPERATOR:
            raise web.HTTPForbidden(text="a viewer's token watches; the operator's commands\n")
        self._same_origin(request)
        if not self.tokens.csrf_holds(token, request.headers.get(CSRF_HEADER, "")):
            raise web.HTTPForbidden(text=f"a command needs the page's CSRF token ({CSRF_HEADER})\n")
        body = await self._body(request)
        who = f"the dashboard's {role} at {request.remote or 'a proxy'}"
        loop = asyncio.get_running_loop()
        if cmd == "estop":                      # straight to the e-stop's datagram socket
            reply = await loop.run_in_executor(None, self.robot.estop, who)
        else:
            reply = await loop.run_in_executor(None, self.robot.command,
                                               {**body, "cmd": cmd, "as": role, "by": who})
        return _json(reply, status=200 if reply.get("ok") else 400)

    async def _body(self, request: web.Request) -> dict[str, Any]:
        """A command's body: a JSON object of UTF-8, or 400 saying what it is not."""
        if not request.can_read_body:
            return {}
        raw = await request.read()
        charset = (request.charset or "utf-8").lower()
        try:
            if charset not in CHARSETS:
                raise ValueError(f"a body in {charset[:40]!r}: expected UTF-8 JSON")
            text = raw.decode("utf-8")
        except (ValueError, UnicodeDecodeError) as exc:
            why = str(exc) if not isinstance(exc, UnicodeDecodeError) else "a body that is not UTF-8"
            self.refusals.refuse("a malformed request", why)
            raise web.HTTPBadRequest(text=f"{why}\n") from None
        if _depth(text) > MAX_DEPTH:
            raise web.HTTPBadRequest(text=f"malformed JSON: nested deeper than {MAX_DEPTH}\n")
        try:
            body = json.loads(text) if text.strip() else {}
        except ValueError as exc:
            raise web.HTTPBadRequest(text=f"malformed JSON: {exc}\n") from None
        if not isinstance(body, dict):
            raise web.HTTPBadRequest(text="expected a JSON object\n")
        return body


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
