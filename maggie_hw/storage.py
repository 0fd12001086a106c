"""Crash-safe file writing: what is on disk is always either the old or the new content."""

from __future__ import annotations

import contextlib
import errno
import os
import stat
import tempfile
from pathlib import Path

from maggie_hw.errors import StateFileError

FULL = (errno.ENOSPC, errno.EDQUOT)    # the errors of a disk that is full (a quota is a disk)
PASSING = (*FULL, errno.EROFS, errno.EIO)   # ... and of a disk that may come back by itself


def passes(exc: OSError, path: Path | None = None) -> bool:
    """Whether ``exc`` (on ``path``) is a condition that passes by itself: a full disk, a
    filesystem mounted read-only (the kernel does so after an error, until it is remounted),
    an I/O error."""
    if exc.errno in PASSING:
        return True
    return path is not None and read_only_filesystem(path)


def read_only_filesystem(path: Path) -> bool:
    """Whether the filesystem holding ``path`` (or its nearest existing parent) is mounted
    read-only."""
    for p in (path, *path.parents):
        with contextlib.suppress(OSError):
            return bool(os.statvfs(p).f_flag & os.ST_RDONLY)
    return False


def fsync_dir(directory: Path) -> None:
    fd = os.open(directory, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _umask() -> int:
    """The process's umask, read without changing it (os.umask would, for every thread)."""
    with contextlib.suppress(OSError, ValueError):
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("Umask:"):
                return int(line.split()[1], 8)
    return 0o022


def atomic_write_bytes(path: Path, data: bytes, mode: int | None = None, gid: int | None = None) -> None:
    """Write ``data`` to ``path`` via a temp file in the same directory, fsync, rename, fsync dir.

    The file gets the mode any new file would (0666 less the umask): a temp file is made 0600,
    and tables written by ``maggie train -o`` for the service to read must not stay so. Or
    ``mode`` and the group ``gid`` (where this process may give it), set before a byte is
    written: a secret is never readable by more than it should be, not even for a moment."""
    directory = path.parent if str(path.parent) else Path(".")
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=directory)
    try:
        os.fchmod(fd, 0o666 & ~_umask() if mode is None else mode)
        if gid is not None:
            with contextlib.suppress(PermissionError):
                os.fchown(fd, -1, gid)
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise
    fsync_dir(directory)


def _kind(mode: int) -> str:
    for test, name in ((stat.S_ISDIR, "a directory"), (stat.S_ISFIFO, "a FIFO"),
                       (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"),
                       (stat.S_ISSOCK, "a socket")):
        if test(mode):
            return name
    return "not a regular file"


def read_bounded(path: Path, limit: int, what: str) -> bytes:
    """The bytes of the regular file at ``path``, read once, at most ``limit`` of them.

    Why not ``read_bytes``: the service reads files an operator names while its decision
    loop waits, so a FIFO (which would block the open or the read forever), a device such
    as ``/dev/zero`` (endless) or a huge file must be refused at once, in one line. The
    file is opened without blocking, checked to be a regular file, and read up to one byte
    past the limit (a file that grows while it is read is refused too)."""
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC)
    except FileNotFoundError:
        raise StateFileError(f"{path}: no such file (expected {what})") from None
    except OSError as exc:
        raise StateFileError(f"{path}: cannot read {what}: {exc.strerror}") from None
    try:
        return read_bounded_fd(fd, path, limit, what)
    finally:
        os.close(fd)


def read_bounded_fd(fd: int, path: Path, limit: int, what: str) -> bytes:
    """``read_bounded`` of a file already open (``fd``, left open; e.g. one an operator's
    console opened and passed over the control socket), named ``path`` in messages."""
    if fd < 0:
        raise StateFileError(f"{path}: not an open file (expected {what})")
    try:
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode):
            raise StateFileError(f"{path}: is {_kind(info.st_mode)}, not a regular file "
                                 f"(expected {what})")
        if info.st_size > limit:
            raise StateFileError(f"{path}: {info.st_size} bytes, more than {what} may be "
                                 f"({limit} bytes)")
        chunks, size = [], 0
        while size <= limit:
            chunk = os.read(fd, min(1 << 20, limit + 1 - size))
            if not chunk:
                break
            chunks.append(chunk)
            size += len(chunk)
        if size > limit:
            raise StateFileError(f"{path}: grew past {limit} bytes while it was read "
                                 f"(expected {what})")
        return b"".join(chunks)
    except OSError as exc:
        raise StateFileError(f"{path}: cannot read {what}: {exc.strerror}") from None
