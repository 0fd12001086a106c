"""The journal's file, line by line: a header, then one line per learning update, load or
plan; read and checked whole before anything is replayed, and reached by the disk in one
place (``append_all``). What the lines mean — replaying them into a learner — is
``journal.LearningStore``'s.

Line format: ``<crc32 hex> <json>\\n``. The first line is a header naming the scenario
(digest), the policy and the format version. The last line is judged by its CRC: a line
whose CRC holds is complete even if a crash took its newline (the newline is put back); one
whose CRC fails is a write a crash interrupted — that update never completed — and is cut
off with a notice. Any other damage is an error naming the file and line, and nothing is
repaired or cut until the header, every line and the snapshot have all been checked.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import logging
import os
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from maggie_hw.errors import StateAccessError, StateFileError, StateWriteError
from maggie_hw.service.state.layout import STATE_MODE
from maggie_hw.storage import FULL, fsync_dir, passes

logger = logging.getLogger(__name__)

NEXT_PREFIX = ".journal.jsonl.next-"       # the temp file a rotation writes the next segment in
FORMAT = "maggie-hw-journal"
VERSION = 2                     # 2: segments; a journal of version 1 is a first segment
READS = (1, 2)


def journal_line(obj: dict[str, Any]) -> bytes:
    text = json.dumps(obj, separators=(",", ":"), sort_keys=True)
    return f"{zlib.crc32(text.encode()):08x} {text}\n".encode()


def parse_line(raw: bytes, path: Path, number: int) -> dict[str, Any]:
    entry = try_parse(raw)
    if isinstance(entry, str):
        raise StateFileError(f"{path}:{number}: corrupt journal line ({entry})")
    return entry


def try_parse(raw: bytes) -> dict[str, Any] | str:
    """The line's object, or why it is not one."""
    try:
        text = raw.decode()
        crc, body = text.split(" ", 1)
        if int(crc, 16) != zlib.crc32(body.encode()):
            return "checksum mismatch"
        obj = json.loads(body)
    except (UnicodeDecodeError, ValueError) as exc:
        return str(exc)
    return obj if isinstance(obj, dict) else "not an object"


MARKS = ("load", "plan")       # journal entries that are not learning updates


def marks_in(path: Path) -> list[dict[str, Any]]:
    """The plan and load lines of the journal at ``path``, in order, up to its first line that
    does not read (a torn tail): for a recording of the run, not for resuming it."""
    out = []
    for raw in path.read_bytes().split(b"\n")[1:]:
        entry = try_parse(raw)
        if isinstance(entry, str):
            break
        if entry.get("kind") in MARKS:
            out.append(entry)
    return out


def updates_in(entries: list[dict[str, Any]]) -> int:
    """Learning updates among journal entries (loads and plans are entries too, not updates)."""
    return sum(1 for e in entries if e.get("kind") not in MARKS)


def steps_in(entries: list[dict[str, Any]]) -> list[int]:
    """The decision-log rows the updates among ``entries`` name (lines written before they
    named one name none)."""
    return [int(e["step"]) for e in entries if isinstance(e.get("step"), int)]


def append_all(fd: int, data: bytes) -> None:
    """Write all of ``data`` to ``fd`` (opened to append) and fsync it: the one place the
    journal reaches the disk."""
    view = memoryview(data)
    while view:
        view = view[os.write(fd, view):]
    os.fsync(fd)


def write_failure(path: Path, what: str, exc: OSError) -> StateWriteError:
    return StateWriteError(f"{path}: cannot write {what}: {exc.strerror or exc}", disk_full=exc.errno in FULL,
                           temporary=passes(exc, path))


def first_update(header: dict[str, Any], path: Path) -> int:
    """The update a segment's first line is (0 in a first segment)."""
    if not header.get("segment"):
        return 0
    try:
        updates = int(header["progress"]["updates"])
    except (KeyError, TypeError, ValueError):
        raise StateFileError(f"{path}:1: a segment's header without its progress") from None
    return updates


@dataclass
class Journal:
    """A journal as read, every line's checksum checked, not yet repaired. Its lines are
    parsed where a start needs them (``entries``): those a snapshot covers are bound to it by
    their digest and need not be read again, so that a start does not parse a segment whole."""

    path: Path
    header: dict[str, Any]
    lines: list[bytes]            # every complete line, newline included, header first
    repair: str = ""              # "", "newline" (put it back) or "cut" (drop a torn tail)
    torn: int = 0                 # bytes of the torn tail

    @property
    def count(self) -> int:
        """Entries after the header."""
        return len(self.lines) - 1

    def entries(self, start: int = 0, updates: int | None = None) -> list[dict[str, Any]]:
        """The entries from the ``start``-th on, parsed and checked: each update's index and
        each mark's ``at`` follow on from ``updates`` (the segment's first, for ``start`` 0)."""
        path = self.path
        if updates is None:
            updates = first_update(self.header, path)
        out = []
        for n, raw in enumerate(self.lines[1 + start:], start=2 + start):
            entry = parse_line(raw.rstrip(b"\n"), path, n)
            if entry.get("kind") in MARKS:
                if entry.get("at") != updates or not isinstance(entry.get("file"), str) \
                        or "/" in entry["file"]:
                    raise StateFileError(f"{path}:{n}: a {entry['kind']} at update {entry.get('at')!r} "
                                         f"of {entry.get('file')!r} where {updates} was expected")
            elif entry.get("index") != updates:
                raise StateFileError(f"{path}:{n}: update {entry.get('index')!r} where "
                                     f"{updates} was expected")
            else:
                updates += 1
            out.append(entry)
        return out


def crc_holds(raw: bytes) -> bool:
    crc, sep, body = raw.partition(b" ")
    try:
        return bool(sep) and int(crc, 16) == zlib.crc32(body)
    except ValueError:
        return False


def read_journal(path: Path, expected: dict[str, Any], snapshot_exists: bool) -> Journal | None:
    """The journal at ``path`` read — its header checked against the one this service writes
    (``expected``), every line's checksum — not yet repaired; None if there is none, or an
    empty one a crash left before its header (and no snapshot: nothing was ever recorded)."""
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        return None
    except IsADirectoryError:
        raise StateAccessError(f"{path}: is a directory, not a journal") from None
    except OSError as exc:
        raise StateAccessError(f"{path}: cannot read the journal: {exc.strerror}") from None
    if not data and not snapshot_exists:
        # created, and the header never written (a crash, a full disk): nothing was ever
        # recorded in it
        logger.warning(f"{path}: empty (its header was never written); starting it afresh")
        return None
    lines = data.split(b"\n")
    tail = lines.pop()                       # b"" when the file ends with its newline
    full = [raw + b"\n" for raw in lines]
    journal = Journal(path, {}, full)
    if tail:
        if isinstance(try_parse(tail), dict):
            full.append(tail + b"\n")         # complete but for its newline
            lines.append(tail)
            journal.repair = "newline"
        else:
            journal.repair, journal.torn = "cut", len(tail)
    if not lines:
        raise StateFileError(f"{path}: empty journal (no header)")
    header = journal.header = parse_line(lines[0], path, 1)
    if header.get("format") != FORMAT:
        raise StateFileError(f"{path}:1: not a maggie-hw journal")
    if header.get("version") not in READS:
        raise StateFileError(f"{path}:1: journal version {header.get('version')!r}, "
                             f"this software reads versions {', '.join(map(str, READS))}")
    if header.get("scenario_digest") != expected["scenario_digest"]:
        raise StateFileError(f"{path}:1: journal of scenario {header.get('scenario')!r} "
                             f"(digest {str(header.get('scenario_digest'))[:12]}), not of "
                             f"{expected['scenario']!r} (digest {expected['scenario_digest'][:12]})")
    if header.get("policy") != expected["policy"]:
        raise StateFileError(f"{path}:1: journal of policy {header.get('policy')!r}, "
                             f"the service runs {expected['policy']!r}")
    for n, raw in enumerate(lines[1:], start=2):
        if not crc_holds(raw):
            raise StateFileError(f"{path}:{n}: corrupt journal line ({try_parse(raw)})")
    return journal


class JournalFile:
    """The live segment's file, opened to append: what is on disk of it (its size and SHA-256),
    each write whole or cut back, a torn tail repaired, and — at a rotation — replaced by the
    next segment's first line in one rename, the descriptor opened before the rename so that
    nothing can fail after it."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._fd: int | None = None
        self.size = 0                           # bytes known to be on disk
        self.sha = hashlib.sha256()             # of those bytes

    def open(self, journal: Journal | None, header: dict[str, Any]) -> None:
        """Open for appending: a new journal begun with ``header``, or ``journal`` (as read)
        with a torn tail cut off or a lost newline put back."""
        path = self.path
        self._fd = self._open(path, os.O_WRONLY | os.O_CREAT | os.O_APPEND)
        if journal is None:
            try:
                self.write(journal_line(header))
                fsync_dir(path.parent)
            except StateWriteError as exc:
                self.close()
                with contextlib.suppress(OSError):
                    path.unlink()           # it holds nothing: the next start begins it again
                raise StateAccessError(str(exc), disk_full=exc.disk_full, temporary=exc.temporary) from None
            return
        good = b"".join(journal.lines)
        if journal.repair == "cut":
            logger.warning(f"{path}: the last line was cut short by a crash; that update never "
                           f"completed and is dropped ({journal.torn} bytes)")
            self._truncate(len(good))
        self.size = len(good) - (1 if journal.repair == "newline" else 0)
        self.sha = hashlib.sha256(good[:self.size])
        if journal.repair == "newline":
            logger.warning(f"{path}: the last line lacked its newline (its checksum holds: the "
                           "update is kept)")
            try:
                self.write(b"\n")
            except StateWriteError as exc:
                raise StateAccessError(str(exc), disk_full=exc.disk_full, temporary=exc.temporary) from None

    def _open(self, path: Path, flags: int) -> int:
        try:
            return os.open(path, flags, STATE_MODE)
        except OSError as exc:
            raise StateAccessError(f"{path}: cannot open the journal for writing: {exc.strerror}",
                                   disk_full=exc.errno in FULL, temporary=passes(exc, path)) from None

    def write(self, data: bytes) -> None:
        """Append ``data`` and fsync; on failure cut the file back to what it was."""
        if self._fd is None:
            raise StateFileError(f"{self.path}: the journal is not open")
        try:
            append_all(self._fd, data)
        except OSError as exc:
            self._truncate(self.size)
            raise write_failure(self.path, "the journal", exc) from None
        self.size += len(data)
        self.sha.update(data)

    def replace(self, first_line: bytes) -> None:
        """Begin the next segment: ``first_line`` in a temp file beside the live one, fsynced,
        renamed over it (the commit); the old segment's bytes stay with their other name."""
        tmp = self.path.with_name(f"{NEXT_PREFIX}{os.getpid()}.tmp")
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
        fd = self._open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_APPEND)
        try:
            append_all(fd, first_line)
            os.replace(tmp, self.path)
        except OSError as exc:
            os.close(fd)
            with contextlib.suppress(OSError):
                tmp.unlink()
            raise write_failure(self.path, "the journal's next segment", exc) from None
        with contextlib.suppress(OSError):
            fsync_dir(self.path.parent)
        self.close()
        self._fd, self.size, self.sha = fd, len(first_line), hashlib.sha256(first_line)

    def _truncate(self, size: int) -> None:
        with contextlib.suppress(OSError):
            os.truncate(self.path, size)

    def close(self) -> None:
        if self._fd is not None:
            with contextlib.suppress(OSError):
                os.close(self._fd)
            self._fd = None
