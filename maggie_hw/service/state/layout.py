"""The files of a state directory besides the journal's lines: their names, what ``--fresh``
sets aside, what a kill leaves behind, and the plan files a snapshot makes unneeded. The
service holds the directory's lock whenever these run.
"""

from __future__ import annotations

import contextlib
import logging
import re
from pathlib import Path

from maggie_hw.storage import fsync_dir

logger = logging.getLogger(__name__)

STATE_MODE = 0o640                         # every file of the state: the service's, its group may read
JOURNAL = "journal.jsonl"
SNAPSHOT = "qtables.npz"
DECISION_LOG = "decisions.sqlite"
SQLITE_SIDES = ("-wal", "-shm")            # SQLite's files beside a database in WAL mode
LOADED = "loaded-{:04d}.npz"
PLANNED = "plan-{:06d}.npz"
SEGMENT = "journal-{:06d}.jsonl"           # an archived segment of the journal (service.state.segments)
BASE = "base-{:06d}.npz"                   # the learned state a segment starts from
ROTATED_LOG = "decisions-{:06d}.sqlite"    # a rotated decision log (service.state.retention)
SET_ASIDE = ".old-"                        # in the name of a file --fresh or retention set aside
NUMBERED = {"journal": SEGMENT, "base": BASE, "decisions": ROTATED_LOG, "plan": PLANNED, "loaded": LOADED}


def _pattern(name: str) -> re.Pattern[str]:
    """A numbered file's name as its format above writes it, the number its one group."""
    head, rest = name.split("{:0", 1)
    digits, tail = rest.split("d}", 1)
    return re.compile(re.escape(head) + rf"(\d{{{int(digits)}}})" + re.escape(tail))


_PATTERNS = {kind: _pattern(name) for kind, name in NUMBERED.items()}
ROBOT_TIME = "robot_time.json"             # how far robot time has gone (service.state.robot_time)
ESTOP_LATCH = "estop.json"                 # the e-stop's latch: never the run's, never set aside
# the temp files of storage.atomic_write_bytes, and of a rotation's next segment (state.journal)
TEMP_PREFIXES = (f".{SNAPSHOT}.", ".plan-", ".loaded-", ".base-", f".{JOURNAL}.next-", f".{ESTOP_LATCH}.")


def run_files(state_dir: Path) -> list[Path]:
    """Every file of the run a state directory holds: the journal (its segments and their
    bases) and its snapshot, the plans and tables it names, the decision log and its rotated
    pieces (with SQLite's files beside them), and how far its robot time went. Not the
    e-stop's latch: a fresh learning state is no release."""
    named = sorted(p for kind in ("journal", "base", "plan", "loaded") for _, p in numbered(state_dir, kind))
    logs = [*(p for _, p in numbered(state_dir, "decisions")), state_dir / DECISION_LOG]
    logs += [log.with_name(log.name + side) for log in logs for side in SQLITE_SIDES]
    return [p for p in (state_dir / JOURNAL, state_dir / SNAPSHOT, *named, *logs, state_dir / ROBOT_TIME)
            if p.exists() and not set_aside_name(p.name)]


def numbered(state_dir: Path, kind: str) -> list[tuple[int, Path]]:
    """A state directory's numbered files of one kind, by number: "journal" (archived
    segments), "base", "decisions" (rotated logs), "plan" or "loaded". A name that only looks
    like one (another count of digits, a suffix after it) is none of them."""
    pattern = _PATTERNS[kind]
    return sorted((int(m.group(1)), p) for p in state_dir.glob(f"{kind}-*")
                  if (m := pattern.fullmatch(p.name)))


def set_aside_name(name: str) -> bool:
    """Whether a file's name says it was set aside (the operator's: never counted, removed or read)."""
    return SET_ASIDE in name


def set_aside(state_dir: Path, stamp: str) -> list[Path]:
    """Move the run's files out of the way (``--fresh``): renamed, never deleted — the plans
    and tables the old journal names and the old decision log go with it. A decision log's
    WAL files keep its name before their suffix, so the log set aside still opens whole."""
    moved = []
    for p in run_files(state_dir):
        base, side = next(((p.name[:-len(s)], s) for s in SQLITE_SIDES if p.name.endswith(s)),
                          (p.name, ""))
        target = p.with_name(f"{base}{SET_ASIDE}{stamp}{side}")
        p.rename(target)
        moved.append(target)
    if moved:
        fsync_dir(state_dir)
    return moved


def clean_orphans(state_dir: Path, plans: int, loads: int) -> None:
    """Files a kill left behind: temp files of snapshots, plans and loads whose write it
    interrupted, and plan or loaded files written whose journal line never was (after the
    ``plans``-th plan and the ``loads``-th load: the next one of that number is written
    afresh)."""
    unused = [state_dir / PLANNED.format(n) for n in range(plans + 1, plans + 3)]
    unused += [state_dir / LOADED.format(n) for n in range(loads + 1, loads + 3)]
    for path in [*state_dir.glob(".*.tmp"), *unused]:
        if not (path.name.startswith(TEMP_PREFIXES) or path in unused) or not path.is_file():
            continue
        with contextlib.suppress(OSError):
            path.unlink()
            logger.warning(f"{path}: removed, a write a crash interrupted")


def prune_plans(state_dir: Path, oldest: int, newest: int) -> int:
    """Plan files a snapshot has made unneeded, ``oldest`` up to ``newest`` (not it): a restart
    replays only the lines after the snapshot, and holds the last plan. The oldest kept now."""
    for old in range(oldest, newest):
        with contextlib.suppress(OSError):
            (state_dir / PLANNED.format(old)).unlink()
    return max(oldest, newest)
