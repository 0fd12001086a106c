"""The decision log: one SQLite row per step, from which reports and plots are computed.

Each row holds what the robot perceived, what it chose, what came of it and the exact
wellbeing integrals of the step, so ``maggie report`` reproduces Table 3 without any
other file, and ``maggie plot`` redraws the Q-values from the updates the rows carry.

The service writes a step's row before its update's journal line, so a crash can leave a
row whose update never became durable — never a durable update without its row. On restart
``forget_updates_from`` marks such rows: the step happened, its learning did not survive.
A log that cannot be written (read-only, disk full) is a StateAccessError, not a corrupt
file: starting afresh would not help.

Schema 2 adds the levels (the battery) before and after each step, which ``maggie
calibrate`` needs; schema 3 the readings the boards reported while the step ran (level,
seconds after the step began, reading) and whether it was experience of the world (not a
failure of the robot's own boards); schema 4 the moves the world made that the scenario says
it cannot (``robot.surprises``) and each change of an object's state seen, at its time
(what the estimator times an event by); schema 5 the operator's acts — each e-stop, release,
pause and resume, at its robot time, with who asked (table ``acts``). The service upgrades an
older log of its own in place on opening (its old rows have no levels, ``{}``, no readings
and no surprises, ``[]``, no acts); a reader reads it as it is, with those defaults.
"""

from __future__ import annotations

import contextlib
import json
import os
import sqlite3
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from maggie_hw.errors import MaggieError, StateAccessError, StateFileError, StateWriteError
from maggie_hw.service.state.layout import SQLITE_SIDES, STATE_MODE
from maggie_hw.storage import FULL, fsync_dir, read_only_filesystem

SCHEMA_VERSION = 5
BUSY_MS = 5000                  # sqlite3's own wait for a lock (its default timeout)
LOST_UPDATE = " [its learning update was lost in a crash: not in the journal]"
LOST_FROM_JOURNAL = " [its learning update is missing from the journal: lost]"
# SQLite's codes for "the file is fine, it cannot be used here": no corruption among them
ACCESS_ERRORS = {"SQLITE_READONLY", "SQLITE_CANTOPEN", "SQLITE_FULL", "SQLITE_IOERR", "SQLITE_PERM",
                 "SQLITE_BUSY", "SQLITE_LOCKED", "SQLITE_AUTH"}


def _primary(exc: sqlite3.Error) -> str:
    """SQLITE_IOERR of SQLITE_IOERR_WRITE, and so on."""
    name = getattr(exc, "sqlite_errorname", "") or ""
    return "_".join(name.split("_")[:2])


def _is_access(exc: sqlite3.Error) -> bool:
    return _primary(exc) in ACCESS_ERRORS


def _passes(exc: sqlite3.Error, path: Path) -> bool:
    """SQLite's way of saying a condition that passes by itself: a full disk, an I/O error
    (what a full disk is, to SQLite, as often as not), a busy lock, a filesystem mounted
    read-only."""
    return _primary(exc) in ("SQLITE_FULL", "SQLITE_IOERR", "SQLITE_BUSY", "SQLITE_LOCKED") or \
        (_primary(exc) == "SQLITE_READONLY" and read_only_filesystem(path))
SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS steps (
    id INTEGER PRIMARY KEY,
    time_s REAL NOT NULL,            -- robot time when the step started
    duration_s REAL NOT NULL,
    phase TEXT NOT NULL,
    drives TEXT NOT NULL,            -- JSON {drive: value} before the step
    drives_after TEXT NOT NULL,
    motivations TEXT NOT NULL,       -- JSON {motivation: value} before the step
    dominant TEXT NOT NULL,
    states TEXT NOT NULL,            -- JSON {object: state} before the step
    states_after TEXT NOT NULL,
    action TEXT NOT NULL,
    status TEXT NOT NULL,
    reason TEXT NOT NULL,
    reward REAL NOT NULL,
    wellbeing REAL NOT NULL,
    wellbeing_after REAL NOT NULL,
    wb_integral REAL NOT NULL,       -- integral of Wb over the step (exact)
    secure_s REAL NOT NULL,          -- time of the step with Wb >= secure
    depleted INTEGER NOT NULL,
    update_index INTEGER,            -- the learning update it caused, if any
    q_object TEXT, q_inner TEXT, q_state TEXT, q_after REAL,
    levels TEXT NOT NULL DEFAULT '{}',        -- JSON {level: value} before the step (schema 2)
    levels_after TEXT NOT NULL DEFAULT '{}',
    readings TEXT NOT NULL DEFAULT '[]',      -- JSON [[level, s after the start, reading]] (schema 3)
    world INTEGER NOT NULL DEFAULT 1,         -- experience of the world (not the robot's own failure)
    unexpected TEXT NOT NULL DEFAULT '[]',    -- JSON [[object, from, to, during]] seen since the last
                                              -- step: moves the scenario says cannot happen (schema 4)
    moves TEXT                                -- JSON [[object, state, s after the start]]: each change
                                              -- seen since the last step (NULL: not known; schema 4)
);
CREATE TABLE IF NOT EXISTS acts (             -- the operator's acts (schema 5)
    id INTEGER PRIMARY KEY,
    time_s REAL,                              -- robot time it was taken at (NULL: not yet known)
    utc TEXT NOT NULL,
    act TEXT NOT NULL,                        -- estop, release, pause, resume, phase NAME
    by TEXT NOT NULL                          -- who asked: the door, the program, pid and uid
);
"""
# the columns each schema added, to bring an older log up to date
UPGRADES = {1: (("levels", "TEXT NOT NULL DEFAULT '{}'"), ("levels_after", "TEXT NOT NULL DEFAULT '{}'")),
            2: (("readings", "TEXT NOT NULL DEFAULT '[]'"), ("world", "INTEGER NOT NULL DEFAULT 1")),
            3: (("unexpected", "TEXT NOT NULL DEFAULT '[]'"), ("moves", "TEXT")),
            4: ()}                   # schema 5's table ``acts``: made by SCHEMA's script


# what a row of an older schema, read as it is, has for the columns added since
DEFAULTS = {"levels": "{}", "levels_after": "{}", "readings": "[]", "world": 1, "unexpected": "[]",
            "moves": None}
JSON_COLUMNS = ("drives", "drives_after", "motivations", "states", "states_after", "levels",
                "levels_after", "readings", "unexpected", "moves")


class DecisionLog:
    """A decision log: the service's, written (``create``: made if missing, an older schema
    upgraded in place), or anyone's, read (``create=False``: opened read-only — a reader never
    writes the robot's log, not even to upgrade it, and reads it while the service writes it).

    Steps are numbered over a rotated set: a log that continues another (``continues``: the
    rotated log's last id and where its last step ended) numbers its first step after it.
    ``wal_bytes``: the write-ahead log is put into the log and cut back once it is this long
    (0: SQLite's own, 1000 pages), so that it fits in the state's retention."""

    def __init__(self, path: str | Path, scenario_name: str = "", create: bool = True,
                 policy: str = "", continues: tuple[int, float] | None = None,
                 wal_bytes: int = 0) -> None:
        self.path = Path(path)
        self.wal_bytes = wal_bytes
        self.readonly = not create
        self._closed = False                    # a rotation could not begin it again yet
        self._again: tuple[str, str, tuple[int, float] | None] = ("", "", None)
        if not create and not self.path.is_file():
            raise StateFileError(f"{self.path}: no such decision log")
        try:
            if create:
                if not self.path.exists():          # 0640, as the journal (its WAL files take its mode)
                    os.close(os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_CLOEXEC, STATE_MODE))
                self.db = sqlite3.connect(self.path)
                self.db.execute("PRAGMA journal_mode=WAL")
                self.db.execute("PRAGMA synchronous=NORMAL")
                if wal_bytes:
                    page = int(self.db.execute("PRAGMA page_size").fetchone()[0])
                    self.db.execute(f"PRAGMA wal_autocheckpoint = {max(wal_bytes // page, 1)}")
                    self.db.execute(f"PRAGMA journal_size_limit = {int(wal_bytes)}")
                self.db.executescript(SCHEMA)
            else:
                self.db = sqlite3.connect(f"file:{self.path}?mode=ro", uri=True)
            row = self.db.execute("SELECT value FROM meta WHERE key='schema'").fetchone()
            self.db.execute("SELECT 1 FROM steps LIMIT 1").fetchall()
        except sqlite3.Error as exc:
            if create and _is_access(exc):
                raise StateAccessError(f"{self.path}: cannot use the decision log: {exc}",
                                       disk_full=_primary(exc) == "SQLITE_FULL",
                                       temporary=_passes(exc, self.path)) from None
            what = "not a maggie-hw decision log" if "no such table" in str(exc) else "not a decision log"
            raise StateFileError(f"{self.path}: {what} ({exc})") from None
        if row is None:
            if not create:
                raise StateFileError(f"{self.path}: not a maggie-hw decision log")
            first, at = (0, 0.0) if continues is None else continues
            self.db.execute("INSERT INTO meta VALUES ('schema', ?), ('scenario', ?), ('policy', ?), "
                            "('last_id_before', ?), ('continues_at_s', ?)",
                            (str(SCHEMA_VERSION), scenario_name, policy, str(first), repr(at)))
            self.db.commit()
        elif row[0] in {str(v) for v in UPGRADES} and create:
            self._upgrade_from(int(row[0]))
        elif row[0] not in {str(v) for v in (*UPGRADES, SCHEMA_VERSION)}:
            raise StateFileError(f"{self.path}: decision log schema {row[0]}, expected {SCHEMA_VERSION}")
        last = self.db.execute("SELECT MAX(id) FROM steps").fetchone()[0]
        before = self._meta("last_id_before")
        self.next_id = 1 + (last if last is not None else int(before) if before.isdigit() else 0)

    def _upgrade_from(self, version: int) -> None:
        """An older schema -> this one: the columns added since, empty for the rows there."""
        try:
            with self.db:
                have = {r[1] for r in self.db.execute("PRAGMA table_info(steps)")}
                for v in range(version, SCHEMA_VERSION):
                    for col, decl in UPGRADES[v]:
                        if col not in have:
                            self.db.execute(f"ALTER TABLE steps ADD COLUMN {col} {decl}")
                self.db.execute("UPDATE meta SET value=? WHERE key='schema'", (str(SCHEMA_VERSION),))
        except sqlite3.Error as exc:
            if _is_access(exc):
                raise StateAccessError(f"{self.path}: cannot upgrade the decision log: {exc}",
                                       disk_full=_primary(exc) == "SQLITE_FULL") from None
            raise StateFileError(f"{self.path}: cannot upgrade the decision log: {exc}") from None

    def _meta(self, key: str) -> str:
        row = self.db.execute("SELECT value FROM meta WHERE key=?", (key,)).fetchone()
        return row[0] if row else ""

    @property
    def scenario(self) -> str:
        return self._meta("scenario")

    @property
    def policy(self) -> str:
        """The policy the service ran ("" in a log written before it was recorded)."""
        return self._meta("policy")

    def record(self, row: dict[str, Any]) -> None:
        """Add one step's row, committed; StateWriteError (and no row) if it cannot be."""
        values = {"id": self.next_id,
                  **{k: (json.dumps(v) if isinstance(v, (dict, list)) else v) for k, v in row.items()}}
        self._insert("steps", values)
        self.next_id += 1

    def record_act(self, act: str, by: str, robot_s: float | None) -> None:
        """One act of an operator's (an e-stop, a release, a pause), committed; StateWriteError
        if it cannot be (tried again by the caller)."""
        self._insert("acts", {"time_s": robot_s, "utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
                              "act": act, "by": by})

    def _insert(self, table: str, values: dict[str, Any]) -> None:
        """One row into ``table``, committed; StateWriteError (and no row) if it cannot be."""
        if self._closed:
            self._reopen()
        cols, marks = ", ".join(values), ", ".join("?" for _ in values)
        try:
            self.db.execute(f"INSERT INTO {table} ({cols}) VALUES ({marks})", tuple(values.values()))
            self.db.commit()
        except sqlite3.Error as exc:
            with contextlib.suppress(sqlite3.Error):
                self.db.rollback()
            raise StateWriteError(f"{self.path}: cannot write the decision log: {exc}",
                                  disk_full=_primary(exc) == "SQLITE_FULL",
                                  temporary=_passes(exc, self.path)) from None

    def acts(self) -> list[dict[str, Any]]:
        """The operator's acts the log holds (none in a log older than schema 5)."""
        try:
            cur = self.db.execute("SELECT time_s, utc, act, by FROM acts ORDER BY id")
        except sqlite3.Error:
            return []
        return [dict(zip(("time_s", "utc", "act", "by"), r)) for r in cur]

    def forget_updates_from(self, durable: int) -> int:
        """Mark the rows of updates ``durable`` and later (not in the journal); how many. One is
        what a crash leaves (a row is written before its update's line); more are updates the
        journal lost, and their rows say so."""
        try:
            count = self.db.execute("SELECT COUNT(*) FROM steps WHERE update_index >= ?",
                                    (durable,)).fetchone()[0]
            cur = self.db.execute(
                "UPDATE steps SET reason = reason || ?, update_index = NULL, q_object = NULL, "
                "q_inner = NULL, q_state = NULL, q_after = NULL WHERE update_index >= ?",
                (LOST_UPDATE if count <= 1 else LOST_FROM_JOURNAL, durable))
            self.db.commit()
        except sqlite3.Error as exc:
            raise StateAccessError(f"{self.path}: cannot update the decision log: {exc}",
                                   disk_full=_primary(exc) == "SQLITE_FULL") from None
        return cur.rowcount

    def number_on_from(self, last_id: int) -> bool:
        """Rows from here are numbered after ``last_id`` (a row the journal says was written),
        where this log's own rows end before it: its ids never start again. True if they did."""
        if self.next_id > last_id:
            return False
        self.next_id = last_id + 1
        return True

    def last_update(self) -> int | None:
        """The last learning update a step of this log caused (None: none did)."""
        row = self.db.execute("SELECT MAX(update_index) FROM steps").fetchone()
        return None if row is None or row[0] is None else int(row[0])

    def size(self) -> int:
        """Bytes of the log as a database (its write-ahead log's pages included)."""
        count = self.db.execute("PRAGMA page_count").fetchone()[0]
        return int(count) * int(self.db.execute("PRAGMA page_size").fetchone()[0])

    def start_s(self) -> float:
        """Robot time at the start of the first step logged (where it goes on from, for none)."""
        row = self.db.execute("SELECT time_s FROM steps ORDER BY id LIMIT 1").fetchone()
        return self.end_s() if row is None else float(row[0])

    def end_s(self) -> float:
        """Robot time at the end of the last step logged (where the log it continues ended,
        for one with no step yet; 0 for none)."""
        row = self.db.execute("SELECT time_s + duration_s FROM steps ORDER BY id DESC LIMIT 1").fetchone()
        if row is not None:
            return float(row[0])
        at = self._meta("continues_at_s")
        return float(at) if at else 0.0

    def rows(self) -> Iterator[dict[str, Any]]:
        try:
            cur = self.db.execute("SELECT * FROM steps ORDER BY id")
            names = [d[0] for d in cur.description]
            for r in cur:
                row = {**DEFAULTS, **dict(zip(names, r))}
                for k in JSON_COLUMNS:
                    row[k] = None if row[k] is None else json.loads(row[k])
                yield row
        except sqlite3.Error as exc:
            raise StateFileError(f"{self.path}: the decision log does not read ({exc})") from None
        except ValueError as exc:
            raise StateFileError(f"{self.path}: a step that does not read ({exc})") from None

    def rotate(self, to: Path) -> bool:
        """The log, its write-ahead log put in (a plain SQLite file from then on), renamed
        ``to``; this log begins again, empty, at its name, numbering its steps on from the last
        one. False (nothing done) while a reader keeps the write-ahead log in use;
        StateWriteError (the log left as it was) if it cannot be done."""
        try:
            # a rotated log is a plain file: readers open it without the WAL's files beside it;
            # a reader in the middle of a read keeps it from changing: not now, and at once
            # (the loop does not wait on a reader)
            self.db.execute("PRAGMA busy_timeout = 0")
            try:
                mode = self.db.execute("PRAGMA journal_mode=DELETE").fetchone()[0]
            finally:
                self.db.execute(f"PRAGMA busy_timeout = {BUSY_MS}")
        except sqlite3.Error as exc:
            if _primary(exc) in ("SQLITE_BUSY", "SQLITE_LOCKED"):
                return False
            raise StateWriteError(f"{self.path}: cannot rotate the decision log: {exc}",
                                  disk_full=_primary(exc) == "SQLITE_FULL") from None
        if mode != "delete":                            # a reader holds it: not now
            return False
        last_id, at = self.next_id - 1, self.end_s()
        scenario, policy = self.scenario, self.policy
        self.close()
        rotated = False
        try:
            os.replace(self.path, to)                   # the commit: what is left is empty
            rotated = True
            for side in SQLITE_SIDES:
                with contextlib.suppress(FileNotFoundError):
                    self.path.with_name(self.path.name + side).unlink()
            fsync_dir(self.path.parent)
        except OSError as exc:
            if not rotated:
                raise StateWriteError(f"{self.path}: cannot rotate the decision log to {to.name}: "
                                      f"{exc.strerror or exc}", disk_full=exc.errno in FULL) from None
        finally:
            self._again = (scenario, policy, (last_id, at) if rotated else None)
            self._reopen()
        return True

    def _reopen(self) -> None:
        """The log begun again after a rotation; where that fails (a full disk), tried again at
        the next write, which fails meanwhile (the service holds)."""
        scenario, policy, continues = self._again
        try:
            again = DecisionLog(self.path, scenario, policy=policy, continues=continues,
                                wal_bytes=self.wal_bytes)
        except MaggieError as exc:
            self._closed = True
            raise StateWriteError(f"{self.path}: cannot begin the decision log again: {exc}",
                                  disk_full=getattr(exc, "disk_full", False)) from None
        self.db, self.next_id, self._closed = again.db, again.next_id, False

    def close(self) -> None:
        self.db.close()
