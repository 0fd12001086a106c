"""systemd's notification protocol (sd_notify), spoken directly over its datagram socket.

``NOTIFY_SOCKET`` names a Unix datagram socket (``@`` = abstract namespace); each message
is ``KEY=VALUE`` lines. Outside systemd the variable is unset and every call is a no-op.
``WATCHDOG_USEC`` gives the watchdog interval; we ping at half of it.
"""

from __future__ import annotations

import contextlib
import os
import socket
import time


class SystemdNotifier:
    def __init__(self, environ: dict[str, str] | None = None) -> None:
        env = os.environ if environ is None else environ
        address = env.get("NOTIFY_SOCKET", "")
        if address.startswith("@"):
            address = "\0" + address[1:]
        self.address = address or None
        usec = env.get("WATCHDOG_USEC", "")
        self.watchdog_s = int(usec) / 1e6 if usec.isdigit() and int(usec) > 0 else None
        self._next_ping = 0.0
        self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) if self.address else None

    @property
    def enabled(self) -> bool:
        return self._sock is not None

    def notify(self, **fields: str) -> None:
        if self._sock is None or self.address is None:
            return
        text = "\n".join(f"{k}={v}" for k, v in fields.items())
        with contextlib.suppress(OSError):     # systemd gone: nothing to tell
            self._sock.sendto(text.encode(), self.address)

    def ready(self, status: str) -> None:
        self.notify(READY="1", STATUS=status)

    def status(self, text: str) -> None:
        self.notify(STATUS=text)

    def stopping(self) -> None:
        self.notify(STOPPING="1")

    def watchdog(self) -> None:
        """Ping the watchdog if half its interval has passed since the last ping."""
        if self.watchdog_s is None or self._sock is None:
            return
        now = time.monotonic()
        if now >= self._next_ping:
            self.notify(WATCHDOG="1")
            self._next_ping = now + self.watchdog_s / 2

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None
