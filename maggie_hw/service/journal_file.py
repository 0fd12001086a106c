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

import json
import os
import sys
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from maggie_hw.errors import StateAccessError, StateFileError, StateWriteError
from maggie_hw.storage import FULL

FORMAT = "maggie-hw-journal"
VERSION = 1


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


def append_all(fd: int, data: bytes) -> None:
    """Write all of ``data`` to ``fd`` (opened to append) and fsync it: the one place the
    journal reaches the disk."""
    view = memoryview(data)
    while view:
        view = view[os.write(fd, view):]
    os.fsync(fd)


def write_failure(path: Path, what: str, exc: OSError) -> StateWriteError:
    full = exc.errno in FULL
    return StateWriteError(f"{path}: cannot write {what}: {exc.strerror or exc}", disk_full=full)


@dataclass
class Journal:
    """A journal as read, checked, not yet repaired."""

    entries: list[dict[str, Any]]
    lines: list[bytes]            # every complete line, newline included, header first
    repair: str = ""              # "", "newline" (put it back) or "cut" (drop a torn tail)
    torn: int = 0                 # bytes of the torn tail


def read_journal(path: Path, expected: dict[str, Any], snapshot_exists: bool) -> Journal | None:
    """The journal at ``path`` read and checked against the header this service writes
    (``expected``), not yet repaired; None if there is none, or an empty one a crash left
    before its header (and no snapshot: nothing was ever recorded)."""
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
        print(f"maggied: {path}: empty (its header was never written); starting it afresh",
              file=sys.stderr)
        return None
    lines = data.split(b"\n")
    tail = lines.pop()                       # b"" when the file ends with its newline
    full = [raw + b"\n" for raw in lines]
    journal = Journal([], full)
    if tail:
        if isinstance(try_parse(tail), dict):
            full.append(tail + b"\n")         # complete but for its newline
            lines.append(tail)
            journal.repair = "newline"
        else:
            journal.repair, journal.torn = "cut", len(tail)
    if not lines:
        raise StateFileError(f"{path}: empty journal (no header)")
    header = parse_line(lines[0], path, 1)
    if header.get("format") != FORMAT:
        raise StateFileError(f"{path}:1: not a maggie-hw journal")
    if header.get("version") != VERSION:
        raise StateFileError(f"{path}:1: journal version {header.get('version')!r}, "
                             f"this software writes version {VERSION}")
    if header.get("scenario_digest") != expected["scenario_digest"]:
        raise StateFileError(f"{path}:1: journal of scenario {header.get('scenario')!r} "
                             f"(digest {str(header.get('scenario_digest'))[:12]}), not of "
                             f"{expected['scenario']!r} (digest {expected['scenario_digest'][:12]})")
    if header.get("policy") != expected["policy"]:
        raise StateFileError(f"{path}:1: journal of policy {header.get('policy')!r}, "
                             f"the service runs {expected['policy']!r}")
    updates = 0
    for n, raw in enumerate(lines[1:], start=2):
        entry = parse_line(raw, path, n)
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
        journal.entries.append(entry)
    return journal
