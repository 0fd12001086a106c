"""The journal in segments: a robot that lives for a year starts from where its last segment
begins, never from its first day.

A state directory's journal is cut as it grows (``[maggied.retention]``): the live segment is
``journal.jsonl``; the ones before it are ``journal-NNNNNN.jsonl`` (archived, kept while the
retention allows); segment N >= 1 begins from ``base-NNNNNN.npz``, what had been learned when
it began (the tables, or the plan and what the policy remembers — written like a snapshot).
A segment's header names its base with the base's SHA-256, the SHA-256 of the whole segment
before it (the chain), and what the service resumes besides the tables: the progress (update
count, phase, explore time, robot time), how many plans and loads came before, and the last
of each. A start reads the live segment and the snapshot (or, where the snapshot is of an
earlier segment, the base): what it costs does not grow with the robot's age.

Rotation is three steps, each one safe to be killed after:

    1. the next segment's base, written atomically (temp file, fsync, rename);
    2. the live segment given its archive name too (a hard link: one file, two names);
    3. the next segment's header written to a temp file, fsynced and renamed over
       ``journal.jsonl`` — the commit; the archive keeps the old segment's bytes.

What a kill between them leaves is found at the next start (``clean_rotation``): an archive
that is the live file under a second name (2 without 3), a base no header names (1 without
3) — each removed with a line. Nothing reported durable is in a file that is removed: every
update is in the live segment, or in an archived one and in the base after it.
"""

from __future__ import annotations

import contextlib
import hashlib
import logging
import os
from pathlib import Path
from typing import Any

from maggie_hw.errors import StateFileError
from maggie_hw.service.state.journal import MARKS, try_parse
from maggie_hw.service.state.layout import BASE, JOURNAL, SEGMENT, numbered

logger = logging.getLogger(__name__)


def journal_set(state_dir: Path) -> list[Path]:
    """Every segment of the journal still there, oldest first (the live one last)."""
    live = state_dir / JOURNAL
    return [p for _, p in numbered(state_dir, "journal")] + ([live] if live.exists() else [])


def walk(state_dir: Path) -> tuple[list[dict[str, Any]], list[str]]:
    """The plan and load lines of every segment kept, oldest first, and what breaks the chain,
    one line each: a segment missing between two kept, one whose bytes are not those the next
    one's header names (changed or replaced), a line that does not read (in an archived
    segment, which a rotation closed whole, or before the live segment's torn tail) — the
    marks after it in that segment skipped. What retention removed before the first kept is
    no break."""
    marks: list[dict[str, Any]] = []
    breaks: list[str] = []
    before: tuple[int, str, Path] | None = None      # the last segment read: number, SHA-256, path
    for path in journal_set(state_dir):
        try:
            data = path.read_bytes()
        except OSError:
            continue                                  # removed meanwhile (retention)
        lines = data.split(b"\n")
        head = try_parse(lines[0])
        if isinstance(head, str) or not isinstance(head.get("segment", 0), int):
            breaks.append(f"{path}:1: a segment's header that does not read ({head}): skipped")
            before = None
            continue
        n = int(head.get("segment", 0))
        if before is not None and n != before[0] + 1:
            breaks.append(f"{path}: segment {n} follows segment {before[0]} ({before[2].name}): "
                          f"{n - before[0] - 1} segment(s) between them missing")
        elif before is not None and head.get("follows_sha256") != before[1]:
            breaks.append(f"{before[2]}: not the segment {path.name} follows (its SHA-256 is not "
                          "the one that header names): changed or replaced since it was closed")
        for number, raw in enumerate(lines[1:], start=2):
            entry = try_parse(raw) if raw else {}
            if isinstance(entry, str):
                if path.name != JOURNAL or number <= len(lines) - 1:     # not the live tail
                    breaks.append(f"{path}:{number}: a line that does not read ({entry}): its plan "
                                  "and load lines after it skipped")
                break
            if entry.get("kind") in MARKS:
                marks.append(entry)
        before = (n, hashlib.sha256(data).hexdigest(), path)
    return marks, breaks


def check_link(state_dir: Path, header: dict[str, Any]) -> None:
    """At the start: the archived segment the live one follows (if retention kept it) is the
    one its header names; a break is said (readers will read it as it is)."""
    segment = int(header.get("segment", 0))
    archive = state_dir / SEGMENT.format(segment - 1)
    if not segment or not archive.exists():
        return
    try:
        with open(archive, "rb") as f:
            digest = hashlib.file_digest(f, "sha256").hexdigest()
    except OSError:
        return
    if digest != header.get("follows_sha256"):
        logger.warning(f"{archive}: not the segment the live one follows (its SHA-256 is not the "
                       "one the live segment's header names): changed or replaced since it was closed; "
                       "readers of the journal read it as it is")


def segment_header(header: dict[str, Any], segment: int, follows_sha256: str, base_sha256: str,
                   carried: dict[str, Any]) -> dict[str, Any]:
    """The header of segment ``segment``: the journal's own (``header``), where the segment
    begins, and what is carried over (progress, plans, loads, the last of each)."""
    return {**header, "segment": segment, "follows_sha256": follows_sha256,
            "base": {"file": BASE.format(segment), "sha256": base_sha256}, **carried}


def link_archive(state_dir: Path, segment: int) -> Path:
    """Step 2: the live segment under its archive name too (a second name of the same file; one
    a kill left is taken as it is)."""
    live, archive = state_dir / JOURNAL, state_dir / SEGMENT.format(segment)
    if archive.exists() and os.path.samefile(live, archive):
        return archive
    with contextlib.suppress(FileNotFoundError):
        archive.unlink()                # not this segment: a name left by another run's files
    os.link(live, archive)
    return archive


def clean_rotation(state_dir: Path, segment: int) -> None:
    """What a kill during a rotation or a prune left, removed with a line: the live segment's
    archive name (the rotation did not commit), bases after this segment's (never named), and
    bases before it whose segment is gone (retention removed it, and was killed before its
    base)."""
    live = state_dir / JOURNAL
    leftovers = [p for n, p in numbered(state_dir, "base") if n > segment]
    leftovers += [p for _, p in numbered(state_dir, "journal")
                  if live.exists() and os.path.samefile(live, p)]
    for path in leftovers:
        with contextlib.suppress(OSError):
            path.unlink()
            logger.warning(f"{path}: removed, a rotation of the journal a crash interrupted")
    # retention removes a segment, then its base: a kill between left the base for ever
    kept = {n for n, _ in numbered(state_dir, "journal")} | {segment}
    for n, path in numbered(state_dir, "base"):
        if n < segment and n not in kept:
            with contextlib.suppress(OSError):
                path.unlink()
                logger.warning(f"{path}: removed, the base of a segment retention had removed "
                               "(a kill came between the two)")


def refuse_a_lost_live_segment(state_dir: Path, live: Path) -> None:
    """No live segment, yet what only a journal that lived leaves is there — archived
    segments, their bases: the live segment was lost (removed by hand, a restore from a
    backup that missed it). Started over, the old run's bases were removed as "a rotation a
    crash interrupted" and 13,490 updates forgotten; it is refused, and nothing is touched."""
    archives = numbered(state_dir, "journal")
    bases = numbered(state_dir, "base")
    if not archives and not bases:
        return
    newest = max((p for _, p in archives + bases), key=lambda p: p.name)
    raise StateFileError(
        f"{live}: missing, while the journal it ends has {len(archives)} archived "
        f"segment(s) and {len(bases)} base(s) here (the newest {newest.name}): the live segment "
        "was lost, and with it every update since its base; nothing is started over on a "
        "damaged state")
