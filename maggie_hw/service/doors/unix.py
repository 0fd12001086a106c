"""The robot's Unix sockets, bound one way: the path checked, a stale socket replaced, a live
one never taken over, mode 0660 from the first instant; and who is on the other end, as the
kernel says.

The control socket, the e-stop's datagram socket and a web door a proxy fronts are all bound
here: mode 0660 is who may command the robot (the socket's group), so the umask is narrowed
around ``bind`` — a socket is never reachable by more than that, not even for a moment.
"""

from __future__ import annotations

import contextlib
import os
import socket
import struct
from pathlib import Path

from maggie_hw.errors import MaggieError

MAX_SOCKET_PATH = 107           # sun_path holds 108 bytes with the terminating NUL
CRED = struct.Struct("iII")     # struct ucred: pid, uid, gid


def check_socket_path(path: Path) -> None:
    """A path a Unix socket can be bound at, or a MaggieError saying why not."""
    if len(os.fsencode(str(path))) > MAX_SOCKET_PATH:
        raise MaggieError(f"{path}: a Unix socket path may be at most {MAX_SOCKET_PATH} bytes "
                          f"(this one is {len(os.fsencode(str(path)))})")


def socket_is_served(path: Path) -> bool:
    """Whether something accepts connections on the Unix socket at ``path``."""
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
        s.settimeout(1.0)
        try:
            s.connect(str(path))
            return True
        except OSError:
            return False


def bind_unix(path: Path, kind: int, what: str, check_served: bool = True) -> socket.socket:
    """A socket of ``kind`` bound at ``path`` (its directory made), mode 0660; a stale socket
    file replaced — unless another service still answers on it (``check_served``: a stream
    socket's proof; a datagram socket's owner has proved it with its control socket)."""
    check_socket_path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise MaggieError(f"{path.parent}: cannot make the socket's directory: {exc}") from None
    if path.exists() or path.is_symlink():
        if not path.is_socket():
            raise MaggieError(f"{path}: exists and is not a socket; refusing to replace it")
        if check_served and socket_is_served(path):
            raise MaggieError(f"{path}: another service answers on this socket; refusing to take it over")
        with contextlib.suppress(FileNotFoundError):
            path.unlink()                                   # a stale socket of a previous run
    sock = socket.socket(socket.AF_UNIX, kind)
    old = os.umask(0o117)
    try:
        sock.bind(str(path))
    except OSError as exc:
        sock.close()
        raise MaggieError(f"{path}: cannot serve the {what} here: {exc}") from None
    finally:
        os.umask(old)
    os.chmod(path, 0o660)
    return sock


def process_name(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/comm").read_text().strip() or "a process"
    except OSError:
        return "a process"


def _said(pid: int, uid: int) -> str:
    return f"{process_name(pid)} pid {pid} uid {uid}"


def peer_of(sock: socket.socket) -> str:
    """A Unix stream socket's peer as the kernel says (SO_PEERCRED): program, pid and uid."""
    try:
        pid, uid, _ = CRED.unpack(sock.getsockopt(socket.SOL_SOCKET, socket.SO_PEERCRED, CRED.size))
    except OSError:
        return "an unknown client"
    return _said(pid, uid)


def sender_of(ancillary: list[tuple[int, int, bytes]]) -> str:
    """A datagram's sender as the kernel says (SCM_CREDENTIALS, with SO_PASSCRED set)."""
    for level, kind, data in ancillary:
        if level == socket.SOL_SOCKET and kind == socket.SCM_CREDENTIALS and len(data) >= CRED.size:
            pid, uid, _ = CRED.unpack_from(data)
            return _said(pid, uid)
    return "an unknown sender"
