"""The dashboard on a Unix socket behind the shipped nginx site (systemd/maggie-dashboard.nginx),
as on the robot PC, where the service itself keeps no IP: the page, the live stream as it
is pushed (the service's ``X-Accel-Buffering: no`` and the site's ``proxy_buffering off``
keep nginx from holding it back), and commands checked against the browser's own origin.

``.ci/run`` installs nginx (Debian's nginx-light); elsewhere the test is skipped when it is
not installed."""

from __future__ import annotations

import http.client
import json
import os
import shutil
import socket
import subprocess
import threading
from pathlib import Path

import pytest

from maggie_hw.service.config import Address
from maggie_hw.service.doors.dashboard import COOKIE, CSRF_HEADER, Dashboard
from maggie_hw.service.doors.tokens import Tokens

from service_helpers import http_call, wait_until

SITE = Path(__file__).parent.parent / "systemd" / "maggie-dashboard.nginx"
NGINX = shutil.which("nginx") or "/usr/sbin/nginx"
OP = "p" * 43

if not os.path.exists(NGINX):
    if os.environ.get("CI"):
        pytest.fail(f"{NGINX}: no nginx; .ci/run installs it (apt-get install nginx-light)", pytrace=False)
    pytest.skip("no nginx here (apt-get install nginx-light)", allow_module_level=True)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def proxied(tmp_path):
    sock = tmp_path / "dashboard.sock"
    state = {"robot_s": 10.0}
    lock = threading.Lock()
    commands = []

    class Robot:
        def status(self) -> dict:
            with lock:
                return {"state": "running", "robot_s": state["robot_s"], "wellbeing": 14.0}

        def command(self, req: dict) -> dict:
            with lock:
                commands.append(req["cmd"])
            return {"ok": True, req["cmd"]: True}

        def estop(self, by: str) -> dict:
            with lock:
                commands.append("estop")
            return {"ok": True, "estop": True}

    dash = Dashboard(Address(unix=sock), Tokens(OP, "w" * 43), Robot(), {"scenario": "lab"},
                     hosts=("robot.lab",))
    dash.start_serving()
    port = free_port()
    site = SITE.read_text().replace("unix:/run/maggie/dashboard.sock", f"unix:{sock}") \
        .replace("listen 8321;", f"listen 127.0.0.1:{port};") \
        .replace("/var/log/nginx/access.log", str(tmp_path / "access.log"))
    assert f"unix:{sock}" in site and f"127.0.0.1:{port}" in site and "access.log" in site
    temp = "".join(f"{kind}_temp_path {tmp_path}/{kind};\n" for kind in
                   ("client_body", "proxy", "fastcgi", "uwsgi", "scgi"))
    (tmp_path / "nginx.conf").write_text(
        f"daemon off; user root; worker_processes 1; pid {tmp_path}/nginx.pid;\n"
        f"error_log {tmp_path}/error.log;\nevents {{}}\n"
        # Debian's own: every request logged in the combined format, at the http level
        f"http {{\naccess_log {tmp_path}/access-default.log;\n{temp}{site}\n}}\n")
    nginx = subprocess.Popen([NGINX, "-c", str(tmp_path / "nginx.conf"), "-p", str(tmp_path)],
                             stderr=subprocess.PIPE, text=True)
    try:
        def up() -> bool:
            try:
                return get(port, "/")[0] == 401
            except OSError:
                assert nginx.poll() is None, nginx.stderr.read()
                return False
        assert wait_until(up, timeout=60)
        yield port, state, lock, commands, dash
    finally:
        nginx.terminate()
        nginx.wait(timeout=30)
        dash.stop_serving()


def get(port, path, headers=None, method="GET", body=None):
    return http_call("127.0.0.1", port, method, path, headers, body)


def test_the_dashboard_behind_the_shipped_nginx_site(proxied):
    port, state, lock, commands, _ = proxied
    status, headers, _ = get(port, "/api/session", {"Authorization": f"Bearer {OP}"}, "POST")
    assert status == 200 and headers["Set-Cookie"].startswith(f"{COOKIE}_{port}={OP};")
    cookie = {"Cookie": f"{COOKIE}_{port}={OP}"}
    status, _, page = get(port, "/", cookie)
    assert status == 200 and Tokens.csrf(OP) in page

    # the stream comes through as it is pushed
    conn = http.client.HTTPConnection("127.0.0.1", port, timeout=30)
    try:
        conn.request("GET", "/api/stream", headers=cookie)
        r = conn.getresponse()
        assert r.status == 200

        def event() -> dict:
            while not (line := r.fp.readline()).startswith(b"data: "):
                assert line, "the stream ended"
            return json.loads(line[6:])
        assert event()["about"] == {"scenario": "lab"}
        with lock:
            state["robot_s"] = 20.0
        while (e := event())["status"]["robot_s"] != 20.0:
            pass
        assert e["trace"] == [[20.0, 14.0]]
    finally:
        conn.close()

    # the origin check sees the browser's host and scheme through the proxy
    here = f"http://127.0.0.1:{port}"
    command = {**cookie, CSRF_HEADER: Tokens.csrf(OP), "Content-Type": "application/json"}
    assert get(port, "/api/estop", {**command, "Origin": "http://evil.example"}, "POST", "{}")[0] == 403
    assert get(port, "/api/estop", {**command, "Origin": f"https://127.0.0.1:{port}"}, "POST", "{}")[0] == 403
    status, _, text = get(port, "/api/estop", {**command, "Origin": here}, "POST", "{}")
    assert status == 200 and json.loads(text)["ok"] and commands == ["estop"]
    # the proxy's own body limit, and the service's behind it
    status, _, text = get(port, "/api/pause", {**command, "Origin": here}, "POST", "{" + " " * 8000 + "}")
    assert status == 413 and "nginx" in text.lower()           # nginx's own limit, before the service
    assert commands == ["estop"]
    # and the stream unbuffered by the site itself, not only by the service's header
    stream_block = SITE.read_text().split("location = /api/stream", 1)[1].split("}", 1)[0]
    assert "proxy_buffering off;" in stream_block and "proxy_read_timeout 1h;" in stream_block


def test_the_token_never_reaches_nginxs_log_and_behind_tls_the_cookie_is_secure(proxied, tmp_path):
    """Debian's nginx logs every request line (``access_log`` at the http level, which group
    adm reads), and its error log the line of a request it could not pass on (the service
    down, or at its cap): the first visit's ``/?token=`` was in both. The token now never is
    in an address: the page signs in with its fragment's token in a header. Behind TLS (the
    proxy says https) the cookie is Secure and ``__Host-``-named, which no other site on the
    host can set."""
    port, *_, dash = proxied
    assert get(port, "/")[0] == 401                                # the page that signs in
    assert get(port, "/api/session", {"Authorization": f"Bearer {OP}"}, "POST")[0] == 200
    assert get(port, "/api/status", {"Cookie": f"{COOKIE}_{port}={OP}"})[0] == 200
    assert get(port, f"/?token={OP}")[0] == 400                     # an old address: refused
    # nginx writes a request's line once it has answered it: read it when it is there
    assert wait_until(lambda: '"GET /api/status HTTP/1.1" 200' in (tmp_path / "access.log").read_text())

    conn = http.client.HTTPConnection("localhost")
    conn.sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    conn.sock.settimeout(30)
    conn.sock.connect(str(tmp_path / "dashboard.sock"))
    try:
        conn.request("POST", "/api/session", headers={"Host": "robot.lab:8443", "X-Forwarded-Proto": "https",
                                                      "Authorization": f"Bearer {OP}"})
        r = conn.getresponse()
        cookie = r.getheader("Set-Cookie")
    finally:
        conn.close()
    assert r.status == 200
    assert cookie.startswith(f"__Host-{COOKIE}_8443={OP};") and "Secure" in cookie and "Path=/" in cookie
    assert "Domain" not in cookie and "HttpOnly" in cookie
    dash.stop_serving()                                            # the service down: nginx's error log
    assert get(port, "/api/session", {"Authorization": f"Bearer {OP}"}, "POST")[0] == 502
    assert wait_until(lambda: "/api/session" in (tmp_path / "error.log").read_text())
    for log in ("access.log", "error.log", "access-default.log"):
        text = (tmp_path / log).read_text() if (tmp_path / log).exists() else ""
        assert OP not in text, log
