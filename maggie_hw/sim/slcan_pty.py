"""An slcan (Lawicel) USB-CAN adapter, emulated on a pseudo-terminal.

The robot opens the pty's path with python-can's own ``slcan`` interface, exactly as it
opens the real adapter (``/dev/maggie-can``). On the other side of the "adapter" is a
python-can bus — in ``maggie hardware-sim`` the virtual bus the emulated boards live on —
so the hardware can run as its own process. Supported commands: ``O``/``L`` open, ``C``
close, ``S<n>``/``s..`` bitrate, ``V``/``v`` version, ``N`` serial number, ``F`` status,
``t``/``T``/``r``/``R`` frames; anything else is answered with BEL, as the firmware does.

Like the firmware, it holds at most ``MAX_LINE`` bytes of a command: a longer run without a
CR is dropped (answered with one BEL) and the adapter resynchronises at the next CR, so
input without a CR costs constant memory and time. ``line_noise`` puts raw bytes on the
USB side, as a glitching adapter or cable would — to test that the robot survives them; bytes
asked for before the robot has opened the channel are held until it has (sent earlier, the
serial port's open would flush them and the robot would never see them).
"""

from __future__ import annotations

import contextlib
import os
import select
import threading
import tty

import can

OK, ERROR = b"\r", b"\a"
MAX_LINE = 32              # the longest command, T + 8 id digits + dlc + 16 data digits, is 26


def encode_frame(msg: can.Message) -> bytes:
    """The slcan line for ``msg`` (classic CAN)."""
    if msg.is_extended_id:
        head = ("R" if msg.is_remote_frame else "T") + f"{msg.arbitration_id:08X}"
    else:
        head = ("r" if msg.is_remote_frame else "t") + f"{msg.arbitration_id:03X}"
    body = "" if msg.is_remote_frame else bytes(msg.data).hex().upper()
    return (head + str(msg.dlc) + body).encode() + OK


def decode_frame(line: str) -> can.Message | None:
    """The message of an slcan frame line, or None if it is malformed."""
    try:
        kind = line[0]
        extended = kind in "TR"
        n = 8 if extended else 3
        arb = int(line[1:1 + n], 16)
        dlc = int(line[1 + n])
        remote = kind in "rR"
        data = b"" if remote else bytes.fromhex(line[2 + n:2 + n + 2 * dlc])
        if dlc > 8 or (not remote and len(data) != dlc):
            return None
        return can.Message(arbitration_id=arb, is_extended_id=extended, is_remote_frame=remote,
                           dlc=dlc, data=data)
    except (ValueError, IndexError):
        return None


class SlcanPtyAdapter(can.Listener):
    """Bridges a pty (the adapter's USB side) and ``bus`` (its CAN side).

    Add it as a listener of the bus's Notifier, then ``start_bridge()``; ``path`` is the
    serial device to give to python-can."""

    def __init__(self, bus: can.BusABC) -> None:
        self.bus = bus
        self.master, self._slave = os.openpty()
        tty.setraw(self._slave)
        self.path = os.ttyname(self._slave)
        self.is_open = False
        self.frames_in = self.frames_out = self.errors = 0
        self.overlong = 0                 # commands dropped for having no CR in time
        self._write_lock = threading.Lock()
        self._noise = b""                 # line noise held until the robot opens the channel
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def start_bridge(self) -> None:
        self._thread = threading.Thread(target=self._read_loop, name="slcan-pty", daemon=True)
        self._thread.start()

    def stop_bridge(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2)
        for fd in (self.master, self._slave):
            with contextlib.suppress(OSError):
                os.close(fd)

    # CAN side -> USB side
    def on_message_received(self, msg: can.Message) -> None:
        if self.is_open and not msg.is_error_frame:
            self._write(encode_frame(msg))
            self.frames_out += 1

    def on_error(self, exc: Exception) -> None:
        self.errors += 1

    def _write(self, data: bytes) -> None:
        with self._write_lock:
            try:
                os.write(self.master, data)
            except OSError:
                self.errors += 1

    def line_noise(self, data: bytes = b"\xff") -> bool:
        """Send ``data`` to the robot as they are, outside any frame — now if the robot has the
        channel open (True), else right after it opens it (False)."""
        with self._write_lock:
            if not self.is_open:
                self._noise += data
                return False
        self._write(data)
        return True

    # USB side -> CAN side
    def _read_loop(self) -> None:
        buf = bytearray()
        overflow = False                  # dropping a command that grew past MAX_LINE
        while not self._stop.is_set():
            ready, _, _ = select.select([self.master], [], [], 0.05)
            if not ready:
                continue
            try:
                chunk = os.read(self.master, 4096)
            except OSError:
                continue
            start = 0
            while (cut := chunk.find(b"\r", start)) >= 0:
                buf += chunk[start:cut]
                if not overflow and len(buf) > MAX_LINE:
                    self.overlong += 1
                    self._write(ERROR)
                elif not overflow:
                    self._command(buf.decode("ascii", "replace"))
                buf.clear()
                overflow = False
                start = cut + 1
            buf += chunk[start:]
            if len(buf) > MAX_LINE:
                if not overflow:
                    self.overlong += 1
                    self._write(ERROR)
                overflow = True
                buf.clear()

    def _command(self, line: str) -> None:
        if not line:
            self._write(OK)
            return
        c = line[0]
        if c in "OL":
            with self._write_lock:
                self.is_open = True
                noise, self._noise = self._noise, b""
            self._write(OK + noise)
        elif c == "C":
            self.is_open = False
            self._write(OK)
        elif c in "Ss":
            self._write(OK)
        elif c in "Vv":
            self._write(b"V1013\r" if c == "V" else b"v1013\r")
        elif c == "N":
            self._write(b"NMAGG\r")
        elif c == "F":
            self._write(b"F00\r")
        elif c in "tTrR":
            msg = decode_frame(line)
            if msg is None or not self.is_open:
                self._write(ERROR)
                return
            try:
                self.bus.send(msg)
                self.frames_in += 1
                self._write(b"z\r" if c in "tr" else b"Z\r")
            except can.CanError:
                self._write(ERROR)
        else:
            self._write(ERROR)
