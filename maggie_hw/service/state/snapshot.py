"""A snapshot checked before it is trusted, and the files the journal names: what a restart
resumes besides the tables, and whether a snapshot is this run's.

A snapshot records the SHA-256 of the journal's prefix it covers and of its own tables bound
to it, its segment and its counts: a snapshot of another run, of another segment, or of
tables changed since it was written is refused, never resumed.
"""

from __future__ import annotations

import hashlib
import logging
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from maggie_hw.decision.qtables import MAX_TABLES_BYTES
from maggie_hw.errors import StateFileError
from maggie_hw.service.state.journal import Journal
from maggie_hw.storage import read_bounded, read_bounded_fd

logger = logging.getLogger(__name__)


@dataclass
class LearningProgress:
    """What a restart resumes besides the tables."""

    updates: int = 0
    phase: str = "explore"
    explore_s: float = 0.0        # robot time spent exploring so far (the phase schedule)
    robot_s: float = 0.0          # robot time the service has run, over all its lives
    steps: int = 0                # the decision log's last row when the last update was made
                                  # durable: a log that lost rows numbers on from past it


@dataclass(frozen=True)
class SnapshotPlace:
    """Where a snapshot belongs: its file, the journal's live segment (its file and number)
    and the first update the segment holds."""

    snapshot: Path
    journal: Path
    segment: int
    first: int


def check_snapshot(head: dict[str, Any], at: SnapshotPlace, journal: Journal | None,
                   digest_of: Callable[[str], str]) -> tuple[int, int] | None:
    """The updates and journal lines a snapshot whose header is ``head`` covers, once it is
    shown to be this segment's and this run's; None when the live segment's base is to be
    used instead (a snapshot of the segment before, or an older one that names no digest).
    ``digest_of``: the tables' digest bound to a journal digest. StateFileError otherwise."""
    segment = int(head.get("segment", 0))
    if segment < at.segment:                # a kill came between a rotation and its snapshot
        return None
    if segment > at.segment:
        raise StateFileError(f"{at.snapshot}: of segment {segment} of a journal whose live "
                             f"segment {at.journal} is {at.segment}: another run's snapshot")
    snap_updates = int(head.get("updates", 0))
    snap_lines = int(head.get("journal_lines", snap_updates))       # entries it covers
    lines = journal.count if journal else 0
    if snap_updates < at.first or snap_lines > lines:
        raise StateFileError(f"{at.snapshot}: holds {snap_updates} updates in {snap_lines} lines but "
                             f"the journal {at.journal} has only {lines} lines")
    covered = b"".join(journal.lines[:1 + snap_lines]) if journal else b""
    digest, binding = head.get("journal_sha256"), head.get("tables_sha256")
    if digest is None or binding is None:
        # written before snapshots named their journal and their tables: the journal alone is trusted
        logger.warning(f"{at.snapshot}: no journal or tables digest (an older snapshot); "
                       "what it holds is rebuilt from the journal")
        return None
    if digest != hashlib.sha256(covered).hexdigest():
        raise StateFileError(f"{at.snapshot}: its tables are not those of the journal {at.journal} "
                             f"(the digest of its first {snap_updates} updates differs): another "
                             "run's snapshot")
    if binding != digest_of(digest):
        raise StateFileError(f"{at.snapshot}: its tables are not those it was written with (their "
                             f"digest differs from the one bound to the journal {at.journal}): "
                             "another run's tables under this run's header")
    return snap_updates, snap_lines


def kept_file(state_dir: Path, e: dict[str, Any], what: str) -> tuple[Path, bytes]:
    """The file a load or a plan line names and its bytes, checked against its SHA-256."""
    path = state_dir / e["file"]
    data = read_bounded(path, MAX_TABLES_BYTES, f"the {what} at update {e['at']}")
    if hashlib.sha256(data).hexdigest() != e.get("sha256"):
        raise StateFileError(f"{path}: not the {what} the journal says was put in at update "
                             f"{e['at']} (its SHA-256 differs)")
    return path, data


def check_base(state_dir: Path, name: str, sha: str, live: Path) -> Path:
    """The base the live segment ``live`` begins from, once its SHA-256 is the one its header says."""
    path = state_dir / name
    data = read_bounded(path, MAX_TABLES_BYTES, "the base of the journal's live segment")
    if hashlib.sha256(data).hexdigest() != sha:
        raise StateFileError(f"{path}: not the base the journal's live segment {live} begins from "
                             "(its SHA-256 differs)")
    return path


def read_tables(source: Path, fd: int | None, plan: bool) -> bytes:
    """A tables file to load, read once (bounded, a regular file): by name, or from ``fd``
    (the operator's console opened it), ``source`` its name."""
    what = "a tables file of this robot's " + ("plan (maggie train --policy model-based)" if plan
                                               else "Q-tables (maggie train)")
    return read_bounded(source, MAX_TABLES_BYTES, what) if fd is None else \
        read_bounded_fd(fd, source, MAX_TABLES_BYTES, what)
