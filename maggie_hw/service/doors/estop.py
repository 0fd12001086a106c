"""The e-stop's own socket: a datagram, answered at once, whatever the control socket's clients do.

The control socket is a stream socket with a bounded number of clients (``control.py``): a
handful of idle or hostile connections can take every slot, and an e-stop queued behind them
waited 2 s and was refused. An e-stop must always get through, so it has a socket of its own
beside the control socket (``<control socket>.estop``), of another kind: a Unix *datagram*
socket. A datagram holds no connection, so there is no slot to take and nothing to wait for;
one thread reads them and engages the e-stop for each ``{"cmd": "estop"}`` — idempotent, so
a flood of them does no harm beyond engaging it — and answers the sender (the client binds an
address the kernel picks, Linux's autobind, to hear the answer) once the latch is on disk
(``service.state.estop_latch``). Who sent it is the kernel's word (the sender's pid and uid, which
the socket asks for with SO_PASSCRED) and the sender's own (``"by"``: the dashboard names
the page's role and address). Releasing the e-stop is not taken here: that is a deliberate
act, on the control socket.

``send_estop`` is the client: it sends the datagram again every ``RESEND_S`` until it hears
the answer or ``ESTOP_TIMEOUT_S`` has passed.
"""

from __future__ import annotations

import contextlib
import json
import socket
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from maggie_hw.errors import MaggieError
from maggie_hw.service.doors.unix import CRED, bind_unix, sender_of

ESTOP_TIMEOUT_S = 0.5           # the client's deadline for an answer
RESEND_S = 0.1                  # a datagram lost (a queue full) is sent again after this
MAX_DATAGRAM = 512
SUFFIX = ".estop"
CREDENTIALS = socket.CMSG_SPACE(CRED.size)


def estop_socket_path(control: str | Path) -> Path:
    """Where the e-stop socket of the control socket ``control`` is."""
    control = Path(control)
    return control.with_name(control.name + SUFFIX)


Engage = Callable[[str], dict[str, Any]]      # who asked -> what the answer adds (durable or not)


class EstopServer:
    """Engages the e-stop (``engage``, called from its own thread) for every e-stop datagram."""

    def __init__(self, path: Path, engage: Engage) -> None:
        self.path = Path(path)
        self.engage = engage
        self.engaged = 0                # e-stop requests taken
        self.refused = 0                # datagrams that were not one
        self._sock: socket.socket | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()

    def start_serving(self) -> None:
        """Bind the socket (mode 0660, as the control socket's) and serve it. A stale socket
        file is replaced: the control socket, checked first, proves no other service runs."""
        sock = bind_unix(self.path, socket.SOCK_DGRAM, "e-stop socket", check_served=False)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_PASSCRED, 1)     # who sent each datagram
        sock.settimeout(0.2)            # to notice a stop
        self._sock = sock
        self._thread = threading.Thread(target=self._serve, name="estop", daemon=True)
        self._thread.start()

    def _serve(self) -> None:
        sock = self._sock
        assert sock is not None
        while not self._stop.is_set():
            try:
                data, ancillary, _, sender = sock.recvmsg(MAX_DATAGRAM, CREDENTIALS)
            except TimeoutError:
                continue
            except OSError:
                if self._stop.is_set():
                    return
                continue
            reply = self._answer(data, sender_of(ancillary))
            if sender:
                with contextlib.suppress(OSError):      # a sender gone: it will send again
                    sock.sendto(json.dumps(reply).encode(), socket.MSG_DONTWAIT, sender)

    def _answer(self, data: bytes, sender: str) -> dict[str, Any]:
        try:
            request = json.loads(data)
        except (ValueError, UnicodeDecodeError, RecursionError):
            request = None
        if not isinstance(request, dict) or request.get("cmd") != "estop":
            self.refused += 1
            return {"ok": False, "error": 'this socket takes only {"cmd": "estop"}; every other '
                                          "command goes to the control socket"}
        said = request.get("by")
        by = f"{said[:120]} ({sender})" if isinstance(said, str) and said else sender
        try:
            extra = self.engage(f"the e-stop socket: {by}")
        except Exception as exc:                        # never let a request end the thread
            return {"ok": False, "error": f"e-stop not engaged: {type(exc).__name__}: {exc}"}
        self.engaged += 1
        return {"ok": True, "estop": True, **extra}

    def stop_serving(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5)
        if self._sock is not None:
            self._sock.close()
            self._sock = None
        with contextlib.suppress(FileNotFoundError):
            self.path.unlink()


def send_estop(path: str | Path, timeout: float = ESTOP_TIMEOUT_S, by: str = "") -> dict[str, Any]:
    """Engage the e-stop of the service whose e-stop socket is ``path``; its answer. ``by``:
    who asks, in words (the kernel adds the process). Raises MaggieError if it does not
    answer within ``timeout``."""
    deadline = time.monotonic() + timeout
    datagram = json.dumps({"cmd": "estop", **({"by": by} if by else {})}).encode()
    with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as s:
        s.bind("")                                      # an address the kernel picks, for the answer
        last: OSError | None = None
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                break
            try:
                s.sendto(datagram, socket.MSG_DONTWAIT, str(path))
            except (BlockingIOError, ConnectionRefusedError, FileNotFoundError) as exc:
                last = exc                              # a full queue, or not (yet) served
            except OSError as exc:
                raise MaggieError(f"cannot reach maggied's e-stop at {path}: {exc}") from None
            s.settimeout(max(min(RESEND_S, left), 0.001))
            try:
                data = s.recv(MAX_DATAGRAM)
            except TimeoutError:
                continue
            try:
                reply = json.loads(data)
            except ValueError:
                raise MaggieError(f"{path}: unreadable e-stop answer {data[:80]!r}") from None
            if isinstance(reply, dict):
                return reply
    why = f": {last}" if last is not None else ""
    raise MaggieError(f"maggied did not answer the e-stop at {path} within {timeout:g} s{why}")
