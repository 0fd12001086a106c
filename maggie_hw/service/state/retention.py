"""How much of its past a robot's state directory keeps: ``[maggied.retention]``.

    [maggied.retention]
    max_mb = 500          # the state directory's files, at most (the journal's live segment,
                          # its base and the snapshot, the live decision log and the plans in
                          # use are never removed; the rest goes, oldest first, to stay within)
    keep_days = 0         # also remove what ended more than this many robot-days ago (0: only
                          # the size bound)

The journal is cut into segments of ``max_mb`` / 50 and the decision log rotated at
``max_mb`` / 25 (``decisions.sqlite`` → ``decisions-NNNNNN.sqlite``), so that what is never
removed stays a small part of the bound.

The bound holds at every instant, temp files included: after each step the state keeps room
for the most it can write before the next one's upkeep (``room``) — a snapshot's temp
file and a rotation's new base (each the snapshot's size), a plan file, the decision log's
write-ahead log put into it at a rotation, and the step's own lines and row — and what it
holds beyond ``max_mb`` less that room is removed then, not after the next cut.

What is removed, oldest first: an archived segment of the journal with its base and the
tables it loaded, a rotated decision log — what learning needs is in the live segment's
base and the snapshot, never in what is removed. Files ``--fresh`` set aside (``*.old-*``)
are the operator's: neither counted nor removed; so is a rotated log that does not read, set
aside as ``decisions-NNNNNN.sqlite.old-unreadable`` with a line when retention finds it.
"""

from __future__ import annotations

import contextlib
import logging
import os
import sqlite3
import stat
import time
from dataclasses import dataclass
from pathlib import Path

from maggie_hw.errors import StateWriteError
from maggie_hw.service.config import MB, Retention
from maggie_hw.service.state.decision_log import DecisionLog
from maggie_hw.service.state.journal import try_parse
from maggie_hw.service.state.layout import (
    BASE,
    JOURNAL,
    LOADED,
    ROTATED_LOG,
    SET_ASIDE,
    SNAPSHOT,
    SQLITE_SIDES,
    numbered,
    set_aside_name,
)

logger = logging.getLogger(__name__)

STEP_BYTES = 32_768                   # a step's journal lines, decision-log row and pages, at most
DAY_S = 86400.0
SAY_AGAIN_S = 86400.0                 # a file it cannot remove is said again after a (wall) day


def room(state_dir: Path, retention: Retention) -> int:
    """Bytes the state may write before the next step's upkeep: the snapshot's temp file and a
    rotation's new base (each as large as the snapshot), a plan file as large as the newest,
    the write-ahead log put into the decision log at a rotation, and one step's lines and row."""
    snapshot = file_size(state_dir / SNAPSHOT)
    plans = numbered(state_dir, "plan")
    return 2 * snapshot + (file_size(plans[-1][1]) if plans else 0) + retention.wal_bytes + STEP_BYTES


@dataclass
class Unit:
    """Files removed together, and the robot time their record ends at."""

    end_s: float
    paths: list[Path]

    @property
    def size(self) -> int:
        return sum(file_size(p) for p in self.paths)


def file_size(path: Path) -> int:
    """Bytes of ``path``, 0 for a file that is not there (removed meanwhile)."""
    try:
        return path.stat().st_size
    except OSError:
        return 0


def state_size(state_dir: Path) -> int:
    """Bytes of the state directory's files (temp files too), but for those ``--fresh`` set
    aside; a file under two names (a rotation's archive, while it is the live segment) once."""
    seen: dict[tuple[int, int], int] = {}
    with contextlib.suppress(FileNotFoundError):
        for entry in os.scandir(state_dir):
            if set_aside_name(entry.name):
                continue
            try:
                st = entry.stat(follow_symlinks=False)
            except FileNotFoundError:
                continue                        # removed meanwhile
            if stat.S_ISREG(st.st_mode):
                seen[(st.st_dev, st.st_ino)] = st.st_size
    return sum(seen.values())


def rotated_logs(state_dir: Path) -> list[tuple[int, Path]]:
    """The rotated decision logs, by number (the live one is not among them)."""
    return numbered(state_dir, "decisions")


def log_end_s(path: Path) -> float:
    """Robot time at the end of a decision log's last step (-inf for one with none);
    sqlite3.Error where it cannot be read."""
    with contextlib.closing(sqlite3.connect(f"file:{path}?mode=ro", uri=True)) as db:
        row = db.execute("SELECT time_s + duration_s FROM steps ORDER BY id DESC LIMIT 1").fetchone()
    return -float("inf") if row is None or row[0] is None else float(row[0])


UNREADABLE = f"{SET_ASIDE}unreadable"        # a rotated log set aside: the operator's, as --fresh's are


def set_aside_unreadable(path: Path, why: str) -> None:
    """A rotated decision log that does not read, renamed out of the set (never removed, never
    counted: a ``.old-`` file is the operator's), with one line."""
    to = path.with_name(path.name + UNREADABLE)
    n = 1
    while to.exists():
        n += 1
        to = path.with_name(f"{path.name}{UNREADABLE}-{n}")
    try:
        os.rename(path, to)
    except OSError as exc:
        logger.warning(f"warning: {path}: a rotated decision log that does not read ({why}); "
                       f"cannot set it aside: {exc.strerror or exc}")
        return
    for side in SQLITE_SIDES:
        with contextlib.suppress(OSError):
            path.with_name(path.name + side).unlink()
    logger.warning(f"{path}: a rotated decision log that does not read ({why}): set aside as "
                   f"{to.name}, which retention never removes; readers skip it")


def _carried(path: Path) -> tuple[float, int] | None:
    """Where a segment after the first begins, as its header says: (robot time, tables loaded
    before it); None for a first segment or one whose header does not read."""
    try:
        with open(path, "rb") as f:
            head = try_parse(f.readline().rstrip(b"\n"))
    except OSError:
        return None
    if isinstance(head, str) or not head.get("segment"):
        return None
    with contextlib.suppress(KeyError, TypeError, ValueError):
        return float(head["progress"]["robot_s"]), int(head["loads"])
    return None


def units(state_dir: Path) -> list[Unit]:
    """What may be removed, oldest first: each archived segment (with its base and the tables
    its loads kept: those numbered between the loads before it and before the next, as their
    headers say — no segment is read whole), each rotated decision log."""
    out = []
    archives = numbered(state_dir, "journal")
    following = [p for _, p in archives[1:]] + [state_dir / JOURNAL]
    end = -float("inf")
    for (n, path), after in zip(archives, following):
        begins, ends = _carried(path), _carried(after)
        paths = [path, state_dir / BASE.format(n)]
        if ends is not None:
            paths += [state_dir / LOADED.format(k) for k in range(1 + (begins[1] if begins else 0),
                                                                     1 + ends[1])]
            end = max(end, ends[0])     # a header that does not read: no later than the one after
        out.append(Unit(end, [p for p in paths if p.exists()]))
    for _, path in rotated_logs(state_dir):
        try:
            ended = log_end_s(path)
        except sqlite3.OperationalError as exc:
            if "no such table" in str(exc):     # a database, not a decision log
                set_aside_unreadable(path, str(exc))
            continue                            # busy, or cannot be opened now: not removed
        except sqlite3.Error as exc:            # not a database, or a corrupt one
            set_aside_unreadable(path, str(exc))
            continue
        sides = [path.with_name(path.name + side) for side in SQLITE_SIDES]
        out.append(Unit(ended, [path, *[p for p in sides if p.exists()]]))
    return sorted(out, key=lambda u: u.end_s)


class Pruner:
    """Keeps a state directory within its retention (one per service: it says once when what
    it must keep is already over the bound)."""

    def __init__(self, state_dir: Path, retention: Retention) -> None:
        self.dir, self.retention = state_dir, retention
        self._said_over = False
        self._said_cannot: dict[Path, float] = {}    # each file it cannot remove: when it was said
        self.kept_bytes = 0                          # the state's size after the last prune

    def prune(self, now_s: float, keep_room: int = 0) -> list[Path]:
        """Remove, oldest first, what is past ``keep_days`` (robot time ``now_s``) or over
        ``max_mb`` less ``keep_room`` (what may be written before the next prune); the files
        removed."""
        r = self.retention
        bound = r.max_mb * MB - keep_room
        found = units(self.dir)                     # (a piece that does not read is set aside)
        total = state_size(self.dir)
        removed: list[Path] = []
        for unit in found:
            old = r.keep_days > 0 and unit.end_s < now_s - r.keep_days * DAY_S
            if not old and total <= bound:
                break
            total -= unit.size
            for path in unit.paths:
                try:
                    path.unlink()
                    removed.append(path)
                except FileNotFoundError:
                    pass
                except OSError as exc:              # not ours to remove (its mode, a read-only disk)
                    said = self._said_cannot.get(path)
                    if said is None or time.monotonic() - said >= SAY_AGAIN_S:     # each, once a day
                        self._said_cannot[path] = time.monotonic()
                        logger.warning(f"warning: {path}: cannot be removed by the retention: "
                                       f"{exc.strerror or exc}")
        self.kept_bytes = total                     # what the state holds now, by its own count
        if total > bound and not self._said_over:
            self._said_over = True
            logger.warning(f"warning: {self.dir} holds {total / MB:.3f} MB in files it cannot do "
                           f"without (the journal's live segment, its base and snapshot, the live decision "
                           f"log, the plan in use) and keeps room for {keep_room / MB:.3f} MB its next "
                           f"writes need: more than max_mb = {r.max_mb:g}; raise it")
        return removed


def rotated_name(state_dir: Path) -> Path:
    """The name the live decision log is rotated to: the next number."""
    logs = rotated_logs(state_dir)
    return state_dir / ROTATED_LOG.format((logs[-1][0] if logs else 0) + 1)


class Upkeep:
    """Between two skills: the live decision log rotated once it is long enough, and — whenever
    the journal or the log was cut — the state kept within its retention. Each cut and each
    removal is a line on stdout; a rotation that cannot be done, one on stderr (it is tried
    again after the next step)."""

    def __init__(self, state_dir: Path, retention: Retention, segment: int) -> None:
        self.dir, self.retention = state_dir, retention
        self.pruner = Pruner(state_dir, retention)
        self._segment = segment
        self._failed = ""

    def after_step(self, log: DecisionLog, segment: int, updates: int, now_s: float) -> None:
        """The log rotated if it is long enough; the state pruned after a cut, or whenever
        it holds more than ``max_mb`` less the room its next writes need."""
        cut = segment != self._segment
        if cut:
            logger.info(f"the journal's segment {segment} begins at update {updates}")
        self._segment = segment
        if log.size() >= self.retention.log_bytes:
            to = rotated_name(self.dir)
            try:
                if log.rotate(to):
                    cut = True
                    self._failed = ""
                    logger.info(f"{log.path.name} rotated to {to.name}")
            except StateWriteError as exc:
                if str(exc) != self._failed:
                    logger.warning(f"warning: {exc}; tried again after the next step")
                self._failed = str(exc)
        if cut or state_size(self.dir) + room(self.dir, self.retention) > self.retention.max_mb * MB:
            self.prune(now_s)

    def prune(self, now_s: float) -> None:
        keep = room(self.dir, self.retention)
        removed = self.pruner.prune(now_s, keep)
        if removed:
            logger.info(f"retention (max_mb {self.retention.max_mb:g}"
                  + (f", keep_days {self.retention.keep_days:g}" if self.retention.keep_days else "")
                  + f"): removed {', '.join(p.name for p in removed)}; the state holds "
                        f"{self.pruner.kept_bytes / MB:.3f} MB and keeps room for {keep / MB:.3f} MB")
