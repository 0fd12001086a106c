"""The dashboard's doors, over real HTTP against a robot that records what reaches it: tokens
and roles, the sign-in from the address's fragment, the cookie and the page's own credential,
CSRF and origin, sizes and charsets, the number of viewers, the stream."""

from __future__ import annotations

import http.client
import json
import os
import threading

import pytest

from maggie_hw.errors import ConfigFileError, MaggieError
from maggie_hw.service.config import Address, load_config, parse_address
from maggie_hw.service.doors.dashboard import (
    COOKIE,
    CSRF_HEADER,
    MAX_BODY,
    TRACE_POINTS,
    TRACE_SPAN_S,
    Dashboard,
    WellbeingTrace,
)
from maggie_hw.service.doors.tokens import FILES, OPERATOR, VIEWER, Tokens, load_or_make

from service_helpers import http_call, wait_until

OP, VW = "o" * 43, "v" * 43


class Robot:
    """The robot as the doors process sees it (``robot_view.RobotSide``): a status, the
    control socket's replies and the e-stop's datagram, each command recorded."""

    def __init__(self) -> None:
        self.lines: list[dict] = []
        self.robot_s = 100.0
        self.lock = threading.Lock()

    def status(self) -> dict:
        with self.lock:
            return {"state": "running", "robot_s": self.robot_s, "wellbeing": 15.0, "secure": 12.0,
                    "estop": False}

    def command(self, req: dict) -> dict:
        with self.lock:
            self.lines.append(req)
        if req["cmd"] == "phase" and req.get("phase") not in ("explore", "exploit"):
            return {"ok": False, "error": f'"phase" must be "explore" or "exploit", got {req.get("phase")!r}'}
        return {"ok": True, req["cmd"]: True}

    def estop(self, by: str) -> dict:
        with self.lock:
            self.lines.append({"cmd": "estop", "by": by})
        return {"ok": True, "estop": True, "durable": True}

    def commands(self) -> list[dict]:
        with self.lock:
            return list(self.lines)


@pytest.fixture
def served():
    robot = Robot()
    dash = Dashboard(Address("127.0.0.1", 0), Tokens(OP, VW), robot,
                     {"scenario": "lab", "policy": "oql"}, max_viewers=2)
    dash.start_serving()
    try:
        yield dash, robot
    finally:
        dash.stop_serving()


def call(dash, method, path, headers=None, body=None):
    host, port = dash.url.removeprefix("http://").rstrip("/").rsplit(":", 1)
    return http_call(host, int(port), method, path, headers, body)


def port_of(dash) -> int:
    return int(dash.url.removeprefix("http://").rstrip("/").rsplit(":", 1)[1])


def as_(dash, token):
    return {"Cookie": f"{COOKIE}_{port_of(dash)}={token}"}


def post(dash, cmd, token=OP, csrf=None, body=b"{}", content_type="application/json", **headers):
    h = {**as_(dash, token), "Content-Type": content_type, **headers}
    if csrf is not False:
        h[CSRF_HEADER] = Tokens.csrf(token) if csrf is None else csrf
    return call(dash, "POST", f"/api/{cmd}", h, body)


def test_without_the_token_nothing_is_served_and_nothing_commanded(served):
    dash, robot = served
    for path in ("/api/stream", "/api/status"):
        status, _, text = call(dash, "GET", path)
        assert status == 401 and "maggie console dashboard-url" in text, (path, status)
    status, _, page = call(dash, "GET", "/")                 # the page that signs in, with no data
    assert status == 401 and '<meta name="credential" content="">' in page and '"running"' not in page
    assert post(dash, "estop", token="x" * 43)[0] == 401
    assert call(dash, "GET", "/", {"Authorization": "Bearer " + "x" * 43})[0] == 401
    assert call(dash, "POST", "/api/session", {"Authorization": "Bearer " + "x" * 43})[0] == 401
    assert robot.commands() == [] and dash.refused == 6


def test_no_token_in_a_query_the_fragment_signs_in_for_a_cookie_scripts_cannot_read(served):
    """A token in the query string is in every proxy's log (nginx's error log held it): the
    address carries it after #, which the browser keeps; the page posts it in a header."""
    dash, robot = served
    status, _, text = call(dash, "GET", f"/?token={OP}")
    assert status == 400 and "after #" in text and robot.commands() == []
    status, headers, text = call(dash, "POST", "/api/session", {"Authorization": f"Bearer {OP}"})
    assert status == 200 and json.loads(text) == {"ok": True, "role": OPERATOR, "csrf": Tokens.csrf(OP)}
    cookie = headers["Set-Cookie"]
    # the cookie is this dashboard's: its name carries the port (cookies are not bound to one)
    assert cookie.startswith(f"{COOKIE}_{port_of(dash)}={OP};") and "HttpOnly" in cookie
    assert "SameSite=Strict" in cookie and "Path=/" in cookie and "Secure" not in cookie
    assert call(dash, "POST", "/api/session", {"Authorization": f"Bearer {OP}",
                                               "Origin": "http://evil.example"})[0] == 403
    assert call(dash, "GET", "/", {"Cookie": f"{COOKIE}={OP}"})[0] == 401   # another port's name
    status, headers, page = call(dash, "GET", "/", as_(dash, OP))     # a reload: the cookie
    assert status == 200 and f'content="{Tokens.csrf(OP)}"' in page and 'content="operator"' in page
    assert f'<meta name="credential" content="{OP}">' in page        # what its requests carry
    assert "frame-ancestors 'none'" in headers["Content-Security-Policy"]
    assert headers["Server"] == "maggied"                              # no versions named
    status, _, page = call(dash, "GET", "/", as_(dash, VW))           # a viewer's page has no CSRF token
    assert status == 200 and '<meta name="csrf" content="">' in page and 'content="viewer"' in page
    assert call(dash, "GET", "/static/dashboard.js")[0] == 200         # nothing secret in it


def test_a_cookie_another_port_set_cannot_turn_the_pages_estop_off(served):
    """A page on another loopback port can set this page's cookie (cookies are the host's):
    the page sends its own credential in a header, which wins."""
    dash, robot = served
    junk = {"Cookie": f"{COOKIE}_{port_of(dash)}=junk"}
    status, _, text = call(dash, "POST", "/api/estop", {**junk, "Authorization": f"Bearer {OP}",
                                                        CSRF_HEADER: Tokens.csrf(OP)})
    assert status == 200 and json.loads(text)["estop"] is True
    assert robot.commands()[-1]["cmd"] == "estop"
    # aiohttp normalises ../ before the handler; the encoded forms reach it, and only the
    # page's own files are served (dashboard.html sits beside them, it is not one)
    for probe in ("/static/../tokens.py", "/static/..%2Ftokens.py", "/static/%2e%2e%2ftokens.py",
                  "/static/..%2F..%2Fservice%2Ftokens.py", "/static/dashboard.html",
                  "/static/%2Fetc%2Fpasswd"):
        status, _, body = call(dash, "GET", probe, as_(dash, OP))
        assert status == 404 and "def " not in body and "root:" not in body, probe


def test_a_command_needs_the_operator_the_csrf_token_and_this_origin(served):
    dash, robot = served
    assert post(dash, "estop", token=VW)[0] == 403                        # a viewer watches
    assert post(dash, "estop", csrf=False)[0] == 403                       # no CSRF token
    assert post(dash, "estop", csrf=Tokens.csrf(VW))[0] == 403             # another session's
    assert post(dash, "estop", Origin="http://evil.example")[0] == 403
    assert post(dash, "estop", **{"Sec-Fetch-Site": "cross-site"})[0] == 403
    assert post(dash, "load", body=b'{"path": "/etc/shadow"}')[0] == 404   # the console's only
    assert robot.commands() == []
    status, headers, text = post(dash, "estop", Origin=dash.url.rstrip("/"))
    assert status == 200 and json.loads(text) == {"ok": True, "estop": True, "durable": True}
    assert "Access-Control-Allow-Origin" not in headers
    # the body's own "cmd" never replaces the address's
    assert post(dash, "phase", body=b'{"phase": "exploit", "cmd": "load"}')[0] == 200
    status, _, text = post(dash, "phase", body=b'{"phase": "sideways"}')
    assert status == 400 and "explore" in json.loads(text)["error"]
    assert post(dash, "pause", body=b"[1, 2]")[0] == 400
    assert post(dash, "pause", body=b"{nope")[0] == 400
    who = "the dashboard's operator at 127.0.0.1"
    assert robot.commands() == [{"cmd": "estop", "by": who},     # by the e-stop's datagram
                                {"phase": "exploit", "cmd": "phase", "as": "operator", "by": who},
                                {"phase": "sideways", "cmd": "phase", "as": "operator", "by": who}]


@pytest.mark.parametrize("body, content_type, why", [
    (b'{"phase": "\xff\xfe"}', "application/json", "not UTF-8"),
    (b'{"phase": "exploit"}', "application/json; charset=klingon", "expected UTF-8"),
    (b'{"phase": "exploit"}', "application/json; charset=latin-1", "expected UTF-8")])
def test_a_body_not_utf8_or_of_an_unknown_charset_is_400_and_one_line(served, capfd, body, content_type, why):
    dash, robot = served
    status, _, text = post(dash, "phase", body=body, content_type=content_type)
    assert status == 400 and why in text and robot.commands() == []
    err = capfd.readouterr().err
    assert "Traceback" not in err and err.count("\n") <= 1


def test_a_body_over_the_limit_is_refused_unread(served):
    dash, robot = served
    status, _, _ = post(dash, "pause", body=b'{"x": "' + b"a" * MAX_BODY + b'"}')
    assert status == 413 and robot.commands() == []


def read_event(response) -> dict:
    while True:
        line = response.fp.readline()
        assert line, "the stream ended"
        if line.startswith(b"data: "):
            return json.loads(line[6:])


def open_stream(dash, token=OP):
    host, port = dash.url.removeprefix("http://").rstrip("/").rsplit(":", 1)
    conn = http.client.HTTPConnection(host, int(port), timeout=30)
    conn.request("GET", "/api/stream", headers=as_(dash, token))
    return conn, conn.getresponse()


def test_the_stream_pushes_the_status_and_the_wb_trace(served):
    dash, robot = served
    conn, r = open_stream(dash, VW)
    try:
        assert r.status == 200 and r.getheader("Content-Type") == "text/event-stream"
        first = read_event(r)
        assert first["role"] == VIEWER and first["about"] == {"scenario": "lab", "policy": "oql"}
        with robot.lock:
            robot.robot_s = 200.0
        seen = read_event(r)
        while seen["status"]["robot_s"] != 200.0:
            seen = read_event(r)
        assert seen["trace"] == [[200.0, 15.0]]
    finally:
        conn.close()


def test_viewers_are_bounded_the_last_slot_is_the_operators_and_comes_back(served):
    """With every slot taken by viewers the operator's page could not get in; the last slot
    (of 2 here) is kept for an operator, and a refusal says when to try again."""
    dash, _ = served
    viewer = open_stream(dash, VW)
    streams = [viewer]
    try:
        assert viewer[1].status == 200 and read_event(viewer[1])["about"]
        status, headers, text = call(dash, "GET", "/api/stream", as_(dash, VW))
        assert status == 503 and "1 viewers" in text and headers["Retry-After"].isdigit()
        operator = open_stream(dash)                                # the slot kept for it
        streams.append(operator)
        assert operator[1].status == 200 and read_event(operator[1])["role"] == OPERATOR
        assert call(dash, "GET", "/api/stream", as_(dash, OP))[0] == 503   # now all are taken
        viewer[0].close()
        assert wait_until(lambda: dash.viewers == 1, timeout=30)
        again = open_stream(dash, VW)
        streams.append(again)
        assert again[1].status == 200
    finally:
        for conn, _ in streams:
            conn.close()


def test_the_trace_keeps_the_last_hour_at_a_bounded_resolution():
    trace = WellbeingTrace()
    step = TRACE_SPAN_S / TRACE_POINTS                   # 5 robot seconds
    assert trace.add(0.0, 10.0) and not trace.add(step / 2, 11.0) and trace.add(step, 12.0)
    for i in range(2, 2 * TRACE_POINTS):
        trace.add(i * step, 13.0)
    t_last = (2 * TRACE_POINTS - 1) * step
    assert trace.points[-1][0] == t_last and trace.points[0][0] >= t_last - TRACE_SPAN_S
    assert len(trace.points) == TRACE_POINTS + 1
    assert trace.add(1.0, 9.0) and list(trace.points) == [(1.0, 9.0)]   # a state begun afresh


def test_tokens_take_the_sockets_group_and_mode_are_kept_and_a_bad_one_is_remade(tmp_path, capsys):
    sock = tmp_path / "ctl.sock"
    sock.write_text("")
    os.chmod(sock, 0o660)
    old = os.umask(0o077)
    try:
        tokens = load_or_make(tmp_path, sock)
    finally:
        os.umask(old)
    for name in FILES.values():
        st = os.stat(tmp_path / name)
        assert st.st_mode & 0o777 == 0o660 and st.st_gid == os.stat(sock).st_gid
    assert tokens.operator != tokens.viewer and len(tokens.operator) >= 43
    assert load_or_make(tmp_path, sock) == tokens                     # kept over restarts
    os.chmod(tmp_path / FILES[OPERATOR], 0o644)                       # opened up by hand
    assert load_or_make(tmp_path, sock) == tokens
    assert os.stat(tmp_path / FILES[OPERATOR]).st_mode & 0o777 == 0o660
    assert "was mode 0644" in capsys.readouterr().err
    (tmp_path / FILES[OPERATOR]).write_text("")                       # cut short by a crash
    again = load_or_make(tmp_path, sock)
    assert again.viewer == tokens.viewer and again.operator not in ("", tokens.operator)
    assert "not a token; a new one is made" in capsys.readouterr().err
    assert again.role(again.operator) == OPERATOR and again.role(again.viewer) == VIEWER
    assert again.role(tokens.operator) is None and again.role("") is None
    (tmp_path / FILES[VIEWER]).unlink()
    os.mkfifo(tmp_path / FILES[VIEWER])                             # refused at once, not waited on
    with pytest.raises(MaggieError, match="is a FIFO, not a regular file"):
        load_or_make(tmp_path, sock)


@pytest.mark.parametrize("text, expected", [
    ("127.0.0.1:8321", Address("127.0.0.1", 8321)),
    ("0.0.0.0:80", Address("0.0.0.0", 80)),
    ("[::1]:9000", Address("::1", 9000)),
    ("localhost:0", Address("localhost", 0)),
])
def test_addresses(tmp_path, text, expected):
    assert parse_address(text, tmp_path) == expected


@pytest.mark.parametrize("text", ["8321", "127.0.0.1", "127.0.0.1:http", "127.0.0.1:70000", ":80", "unix:"])
def test_a_bad_address_is_one_line_with_its_file_and_line(tmp_path, text):
    config = tmp_path / "maggied.toml"
    config.write_text(f'[maggied]\nhardware = "sim"\n\n[maggied.dashboard]\naddress = "{text}"\n')
    with pytest.raises(ConfigFileError) as err:
        load_config(config)
    said = str(err.value)
    assert said.startswith(f"{config}:5") and ("host:port" in said or "unix:PATH" in said), said


def test_the_dashboard_is_off_unless_its_table_is_there(tmp_path):
    config = tmp_path / "maggied.toml"
    config.write_text('[maggied]\nhardware = "sim"\n')
    assert load_config(config).dashboard is None
    config.write_text('[maggied]\nhardware = "sim"\n[maggied.dashboard]\n')
    on = load_config(config)
    assert on.dashboard == Address("127.0.0.1", 8321) and on.max_viewers == 32
    config.write_text('[maggied]\nhardware = "sim"\n[maggied.dashboard]\nadress = "x:1"\n')
    with pytest.raises(ConfigFileError, match="adress"):
        load_config(config)
    config.write_text('[maggied]\nhardware = "sim"\n[maggied.dashboard]\naddress = "unix:dash.sock"\n')
    assert load_config(config).dashboard == Address(unix=tmp_path / "dash.sock")


def test_a_dashboard_that_cannot_listen_says_where_and_why():
    first = Dashboard(Address("127.0.0.1", 0), Tokens(OP, VW), Robot(), {})
    first.start_serving()
    try:
        port = int(first.url.rstrip("/").rsplit(":", 1)[1])
        second = Dashboard(Address("127.0.0.1", port), Tokens(OP, VW), Robot(), {})
        with pytest.raises(MaggieError, match=f"dashboard at 127.0.0.1:{port}: cannot listen there"):
            second.start_serving()
    finally:
        first.stop_serving()


def test_on_a_unix_socket_for_a_proxy_it_asks_the_same_token(tmp_path):
    import socket as so
    robot = Robot()
    path = tmp_path / "dash.sock"
    path_stale = so.socket(so.AF_UNIX, so.SOCK_STREAM)
    path_stale.bind(str(path))                          # a stale socket of a previous life
    path_stale.close()
    dash = Dashboard(Address(unix=path), Tokens(OP, VW), robot, {}, hosts=("robot",))
    dash.start_serving()
    try:
        assert dash.url == f"unix:{path}" and os.stat(path).st_mode & 0o777 == 0o660

        def get(headers: str) -> bytes:
            with so.socket(so.AF_UNIX, so.SOCK_STREAM) as s:
                s.settimeout(30)
                s.connect(str(path))
                s.sendall(f"GET /api/status HTTP/1.1\r\nHost: robot\r\n{headers}"
                          "Connection: close\r\n\r\n".encode())
                out = b""
                while chunk := s.recv(65536):
                    out += chunk
                return out
        assert get("").startswith(b"HTTP/1.1 401")
        reply = get(f"Authorization: Bearer {VW}\r\n")
        assert reply.startswith(b"HTTP/1.1 200") and b'"state": "running"' in reply
        with pytest.raises(MaggieError, match="another service answers on this socket"):
            Dashboard(Address(unix=path), Tokens(OP, VW), robot, {}).start_serving()
        assert get("").startswith(b"HTTP/1.1 401")          # the first one still serves
    finally:
        dash.stop_serving()


def test_the_console_prints_the_address_with_a_token_and_says_when_it_is_off(tmp_path):
    import socket
    import subprocess
    import sys
    from urllib.request import Request, urlopen

    from service_helpers import Daemon, write_config

    def console(*args):
        return subprocess.run([sys.executable, "-m", "maggie_hw.cli", "console", "--socket",
                               str(tmp_path / "ctl.sock"), *args], capture_output=True, text=True, timeout=60)

    config = write_config(tmp_path, time_scale="100")
    plain = config.read_text()
    taken = socket.socket()
    taken.bind(("127.0.0.1", 0))
    taken.listen()
    port = taken.getsockname()[1]
    for dashboard in ("off", f"127.0.0.1:{port}", "127.0.0.1:0"):
        table = f'[maggied.dashboard]\naddress = "{dashboard}"\n' if dashboard != "off" else ""
        config.write_text(plain + table)
        d = Daemon(config)
        try:
            d.wait_for("maggied: ready")                # the robot runs, whatever the page can do
            r = console("dashboard-url")
            if dashboard == "off":
                assert r.returncode == 2 and "the dashboard is off" in r.stderr
                continue
            if dashboard.endswith(f":{port}"):
                assert r.returncode == 2 and f"127.0.0.1:{port}: cannot listen there" in r.stderr
                continue
            assert r.returncode == 0, r.stderr
            operator = r.stdout.strip()
            viewer = console("dashboard-url", "viewer").stdout.strip()
            tokens = load_or_make(tmp_path / "state", tmp_path / "ctl.sock")
            assert operator.endswith(f"/#token={tokens.operator}")      # a fragment: no server sees it
            assert viewer.endswith(f"/#token={tokens.viewer}")
            assert console("dashboard-url", "admin").returncode == 2
            base = operator.split("#")[0]
            with urlopen(Request(base + "api/status", headers={"Authorization": f"Bearer {tokens.viewer}"}),
                         timeout=30) as reply:
                assert json.loads(reply.read())["status"]["state"] in ("running", "waiting for boards")
        finally:
            assert d.terminate() == 0
    taken.close()


# -- what a connection may cost -----------------------------------------------------------------
@pytest.fixture
def bounded(monkeypatch):
    """A dashboard of 8 connections at most, whose refusals are counted and their lines kept."""
    from maggie_hw.service.doors import web_door
    from maggie_hw.service.doors.limits import Refusals

    monkeypatch.setattr(web_door, "HEAD_TIMEOUT_S", 0.5)
    lines = []
    refusals = Refusals("dashboard", write=lines.append)
    robot = Robot()
    dash = Dashboard(Address("127.0.0.1", 0), Tokens(OP, VW), robot, {"scenario": "lab"},
                     max_connections=8, refusals=refusals)
    dash.start_serving()
    try:
        yield dash, refusals, lines
    finally:
        dash.stop_serving()


def raw_connection(dash, data: bytes = b""):
    import socket as so
    s = so.create_connection(("127.0.0.1", port_of(dash)), timeout=30)
    if data:
        s.sendall(data)
    return s


def test_connections_beyond_the_cap_are_refused_and_half_requests_cut_off(bounded, monkeypatch):
    """4,200 connections each sending half a request took every descriptor the unit allows:
    the service could not write its snapshot. Connections are capped (below the descriptor
    limit: ``doors.budget``) and one that does not finish its request head is cut off."""
    from maggie_hw.service.doors import web_door

    dash, refusals, lines = bounded
    monkeypatch.setattr(web_door, "REQUEST_TIMEOUT_S", 120.0)  # held, however slow the machine
    # each in a request (its head whole, its body to come): none of them idle, none closed for it
    held = [raw_connection(dash, b"POST /api/pause HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Length: 99\r\n\r\n")
            for _ in range(8)]
    try:
        assert wait_until(lambda: len(dash.connections) == 8)
        extra = raw_connection(dash)
        assert extra.recv(100).startswith(b"HTTP/1.1 503")         # told, and closed
        assert extra.recv(100) == b""
        extra.close()
    finally:
        for s in held:
            s.close()
    assert wait_until(lambda: not dash.connections)
    monkeypatch.setattr(web_door, "HEAD_TIMEOUT_S", 0.5)
    slow = [raw_connection(dash, b"GET / HTTP/1.1\r\nHost: 127.0.0.1\r\n") for _ in range(3)]
    try:
        for s in slow:                                             # the half requests: cut off
            s.settimeout(30)
            assert s.recv(100) == b""
        assert wait_until(lambda: not dash.connections)
        assert call(dash, "GET", "/api/status", as_(dash, OP))[0] == 200   # and it serves again
    finally:
        for s in slow:
            s.close()
    assert refusals.counts == {"a connection": 1, "a slow client": 3}
    assert len(lines) == 2                                         # one line per kind


def test_a_flood_of_bad_requests_is_one_line_per_kind_never_a_traceback(bounded, capfd):
    """Each malformed request wrote an 11-line traceback (500 of them, 5,500 lines) and each
    closed event stream 24: journald's rate limit then drops the service's own lines."""
    dash, refusals, lines = bounded
    for _ in range(20):                        # not HTTP at all: aiohttp says nothing of it
        with raw_connection(dash, b"GARBAGE\x00\x01 / HTTP/9\r\n\r\n") as s:
            s.recv(1000)
    for _ in range(100):                       # HTTP, malformed: aiohttp logs a traceback
        with raw_connection(dash, b"GET / HTTP/1.1\r\nHost: x\r\nContent-Length: abc\r\n\r\n") as s:
            assert s.recv(1000).startswith(b"HTTP/1.0 400")
    for _ in range(5):
        conn, r = open_stream(dash, VW)
        read_event(r)
        conn.close()                                               # the viewer goes away
    assert wait_until(lambda: dash.viewers == 0)
    status, _, text = post(dash, "phase", body=b'{"phase": ' + b"[" * 2000 + b"]" * 2000 + b"}")
    assert status == 400 and "nested deeper" in text               # was a 500 (RecursionError)
    assert refusals.counts["a malformed request"] == 100
    err = capfd.readouterr().err
    assert "Traceback" not in err and err.count("\n") <= 2, err[:2000]
    assert len(lines) <= 3 and all(line.count("\n") == 0 for line in lines)


@pytest.mark.parametrize("host, expected", [("127.0.0.1", 200), ("localhost", 200), ("[::1]", 200),
                                            ("rebound.example", 421), ("robot.lab", 200)])
def test_a_host_that_is_not_this_robots_is_refused(host, expected):
    """A page on a name that resolves to the robot (DNS rebinding) could send it the browser's
    requests; names not the robot's own are refused unless configured (``hosts``)."""
    robot = Robot()
    dash = Dashboard(Address("127.0.0.1", 0), Tokens(OP, VW), robot, {}, hosts=("robot.lab",))
    dash.start_serving()
    try:
        status, _, _ = call(dash, "GET", "/api/status", {**as_(dash, OP), "Host": f"{host}:{port_of(dash)}"})
    finally:
        dash.stop_serving()
    assert status == expected


@pytest.mark.parametrize("port", ["\uff18\uff13\uff12\uff11", "\u0668\u0663", "80a"])
def test_a_host_whose_port_is_not_ascii_digits_is_400_not_a_500(served, capfd, port):
    dash, _ = served
    with raw_connection(dash, f"GET /api/status HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nCookie: "
                              f"{COOKIE}_{port_of(dash)}={OP}\r\n\r\n".encode()) as s:
        s.settimeout(30)
        assert s.recv(100).startswith(b"HTTP/1.1 400")
    assert "Traceback" not in capfd.readouterr().err


def test_empty_lines_before_a_slow_head_buy_no_more_than_the_heads_deadline(bounded, monkeypatch):
    """CRLFs before the request line ended the head by its looks, and the connection had the
    whole request's 30 s instead of the head's deadline."""
    from maggie_hw.service.doors import web_door

    dash, refusals, _ = bounded
    monkeypatch.setattr(web_door, "REQUEST_TIMEOUT_S", 600.0)
    s = raw_connection(dash, b"\r\n\r\n\r\nGET / HTTP/1.1\r\n")
    try:
        s.settimeout(60)
        assert s.recv(100) == b""                                  # cut off at the head's 0.5 s
    finally:
        s.close()
    assert refusals.counts.get("a slow client") == 1


def test_idle_connections_give_way_to_one_that_asks(bounded, monkeypatch):
    """64 idle connections from one address shut Prometheus out of /metrics: a full door
    closes the connection idle the longest for a new one."""
    from maggie_hw.service.doors import web_door

    dash, refusals, _ = bounded
    monkeypatch.setattr(web_door, "HEAD_TIMEOUT_S", 120.0)
    held = [raw_connection(dash) for _ in range(8)]
    try:
        assert wait_until(lambda: len(dash.connections) == 8)
        assert call(dash, "GET", "/api/status", as_(dash, OP))[0] == 200   # let in, an idle one closed
        held[0].settimeout(30)
        assert held[0].recv(100) == b""                            # the oldest: closed for it
        assert refusals.counts["an idle connection"] == 1
    finally:
        for s in held:
            s.close()


def test_a_flood_without_the_token_is_turned_away_unread_and_the_operator_is_served(served, monkeypatch):
    """50 clients flooding /api/status with no token kept the door busy: past 20 refusals in
    a second an address's connections are answered 503 unread; another address is served."""
    import socket as so

    from maggie_hw.service.doors import web_door

    monkeypatch.setattr(web_door, "FLOOD_S", 600.0)            # however slow the machine
    dash, robot = served
    for _ in range(25):
        call(dash, "GET", "/api/status")                       # 401 each, then unread 503s
    with so.create_connection(("127.0.0.1", port_of(dash)), timeout=30) as s:
        assert s.recv(100).startswith(b"HTTP/1.1 503")         # turned away at once
    host, port = "127.0.0.1", port_of(dash)
    conn = http.client.HTTPConnection(host, port, timeout=30, source_address=("127.0.0.2", 0))
    conn.request("POST", "/api/estop", body=b"{}", headers={**as_(dash, OP), CSRF_HEADER: Tokens.csrf(OP)})
    assert conn.getresponse().status == 200                      # the operator's tablet: served
    conn.close()
    assert dash.refusals.counts["a flood of refused requests"] >= 1
