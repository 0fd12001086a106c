"""The control socket: newline-delimited JSON requests and replies on a Unix socket.

Requests are ``{"cmd": "status"}``, ``{"cmd": "phase", "phase": "exploit"}``, ... — status,
pause, resume, phase, estop, release, qtable, save. Every request gets exactly one reply
line, ``{"ok": true, ...}`` or ``{"ok": false, "error": "..."}``; a malformed request, an
unknown command or a client that vanishes mid-request never disturbs the service. The
socket file is created with mode 0660 in the runtime directory.
"""

from __future__ import annotations

import contextlib
import json
import os
import socket
import socketserver
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

from maggie_hw.errors import MaggieError

COMMANDS = ("status", "pause", "resume", "phase", "estop", "release", "qtable", "save")
MAX_REQUEST = 64 * 1024

Handler = Callable[[dict[str, Any]], dict[str, Any]]


class _RequestHandler(socketserver.StreamRequestHandler):
    timeout = 30

    def handle(self) -> None:
        server: ControlServer = self.server.control        # type: ignore[attr-defined]
        while True:
            try:
                line = self.rfile.readline(MAX_REQUEST + 1)
            except (TimeoutError, OSError):
                return
            if not line:
                return                                      # client went away
            reply = server.dispatch(line)
            try:
                self.wfile.write((json.dumps(reply) + "\n").encode())
                self.wfile.flush()
            except OSError:
                return


class _Server(socketserver.ThreadingMixIn, socketserver.UnixStreamServer):
    daemon_threads = True
    allow_reuse_address = True


class ControlServer:
    def __init__(self, path: Path, handler: Handler) -> None:
        self.path = Path(path)
        self.handler = handler
        self.requests = 0
        self.errors = 0
        self._server: _Server | None = None
        self._thread: threading.Thread | None = None

    def start_serving(self) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        if self.path.exists() or self.path.is_symlink():
            if not self.path.is_socket():
                raise MaggieError(f"{self.path}: exists and is not a socket; refusing to replace it")
            self.path.unlink()                              # a stale socket of a previous run
        old = os.umask(0o117)
        try:
            self._server = _Server(str(self.path), _RequestHandler)
        finally:
            os.umask(old)
        os.chmod(self.path, 0o660)
        self._server.control = self                         # type: ignore[attr-defined]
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

    def dispatch(self, line: bytes) -> dict[str, Any]:
        self.requests += 1
        if len(line) > MAX_REQUEST:
            return self._error("request too long")
        try:
            request = json.loads(line)
        except (ValueError, UnicodeDecodeError) as exc:
            return self._error(f"malformed JSON: {exc}")
        if not isinstance(request, dict) or not isinstance(request.get("cmd"), str):
            return self._error('expected an object with a "cmd" string, e.g. {"cmd": "status"}')
        if request["cmd"] not in COMMANDS:
            return self._error(f"unknown command {request['cmd']!r} (commands: {', '.join(COMMANDS)})")
        try:
            return {"ok": True, **self.handler(request)}
        except MaggieError as exc:
            return self._error(str(exc))
        except Exception as exc:                            # never let a request kill the service
            return self._error(f"internal error: {type(exc).__name__}: {exc}")

    def _error(self, message: str) -> dict[str, Any]:
        self.errors += 1
        return {"ok": False, "error": message}


def request(path: str | Path, payload: dict[str, Any], timeout: float = 5.0) -> dict[str, Any]:
    """One request to a control socket; the reply (raises MaggieError if unreachable)."""
    try:
        with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
            s.settimeout(timeout)
            s.connect(str(path))
            s.sendall((json.dumps(payload) + "\n").encode())
            data = b""
            while not data.endswith(b"\n"):
                chunk = s.recv(65536)
                if not chunk:
                    break
                data += chunk
    except OSError as exc:
        raise MaggieError(f"cannot reach maggied at {path}: {exc}") from None
    try:
        return json.loads(data)
    except ValueError:
        raise MaggieError(f"{path}: unreadable reply {data[:80]!r}") from None
