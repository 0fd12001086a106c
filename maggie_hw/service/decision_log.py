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
failure of the robot's own boards). An older log is upgraded in place on opening (its old
rows have no levels, ``{}``, and no readings, ``[]``).
"""

from __future__ import annotations

import contextlib
import json
import sqlite3
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from maggie_hw.decision.motivation import MotivationModel
from maggie_hw.decision.observation import kept_readings
from maggie_hw.decision.wellbeing import Wellbeing
from maggie_hw.errors import StateAccessError, StateFileError, StateWriteError
from maggie_hw.loop.step import Step
from maggie_hw.scenario.model import Scenario
from maggie_hw.vocabulary import INFRASTRUCTURE

SCHEMA_VERSION = 3
LOST_UPDATE = " [its learning update was lost in a crash: not in the journal]"
# SQLite's codes for "the file is fine, it cannot be used here": no corruption among them
ACCESS_ERRORS = {"SQLITE_READONLY", "SQLITE_CANTOPEN", "SQLITE_FULL", "SQLITE_IOERR", "SQLITE_PERM",
                 "SQLITE_BUSY", "SQLITE_LOCKED", "SQLITE_AUTH"}


def _primary(exc: sqlite3.Error) -> str:
    """SQLITE_IOERR of SQLITE_IOERR_WRITE, and so on."""
    name = getattr(exc, "sqlite_errorname", "") or ""
    return "_".join(name.split("_")[:2])


def _is_access(exc: sqlite3.Error) -> bool:
    return _primary(exc) in ACCESS_ERRORS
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
    world INTEGER NOT NULL DEFAULT 1          -- experience of the world (not the robot's own failure)
);
"""
# the columns each schema added, to bring an older log up to date
UPGRADES = {1: (("levels", "TEXT NOT NULL DEFAULT '{}'"), ("levels_after", "TEXT NOT NULL DEFAULT '{}'")),
            2: (("readings", "TEXT NOT NULL DEFAULT '[]'"), ("world", "INTEGER NOT NULL DEFAULT 1"))}


class StepRows:
    """Turns a step of a run on ``scenario`` into its decision-log row."""

    def __init__(self, scenario: Scenario) -> None:
        self.scenario = scenario
        self.wellbeing = Wellbeing.of(scenario)
        self.motivation = MotivationModel(scenario)

    def row(self, step: Step, robot_s: float) -> dict[str, Any]:
        """``robot_s``: the step's start (in the service, over all its lives). What it had
        before is the world when the skill began (``step.start``), as its duration counts."""
        s = self.scenario
        obs, after, info, decision, update = step.start, step.after, step.info, step.decision, step.update
        wb = self.wellbeing
        mots = self.motivation.motivations(obs.drives, obs.states)
        row = {
            "time_s": robot_s, "duration_s": info["duration_s"], "phase": step.phase,
            "drives": {d.name: v for d, v in zip(s.drives, obs.drives)},
            "drives_after": {d.name: v for d, v in zip(s.drives, after.drives)},
            "levels": {lv.name: v for lv, v in zip(s.levels, obs.levels)},
            "levels_after": {lv.name: v for lv, v in zip(s.levels, after.levels)},
            "motivations": dict(zip(s.motivations, mots)),
            "dominant": s.inner_states[decision.inner],
            "states": s.state_names(obs.states), "states_after": s.state_names(after.states),
            "action": s.actions[decision.action].name, "status": step.status,
            "reason": step.reason, "reward": step.reward,
            "wellbeing": wb.value(obs.drives), "wellbeing_after": wb.value(after.drives),
            "wb_integral": info["wb_integral"], "secure_s": info["secure_s"],
            "depleted": int(bool(info.get("depleted"))),
            "readings": [[s.levels[li].name, tr - obs.time_s, y]          # those the learner kept
                         for li, tr, y in kept_readings(info.get("readings", ()))],
            "world": int(not info.get(INFRASTRUCTURE, False)),
            "update_index": None, "q_object": None, "q_inner": None, "q_state": None, "q_after": None,
        }
        if update is not None:
            spec = s.actions[update.action]
            o = s.objects[spec.obj]
            row.update(update_index=update.index, q_object=o.name, q_inner=s.inner_states[update.inner],
                       q_state=o.states[update.states[spec.obj]], q_after=update.q_after)
        return row


class DecisionLog:
    def __init__(self, path: str | Path, scenario_name: str = "", create: bool = True,
                 policy: str = "") -> None:
        self.path = Path(path)
        if not create and not self.path.exists():
            raise StateFileError(f"{self.path}: no such decision log")
        try:
            self.db = sqlite3.connect(self.path)
            self.db.execute("PRAGMA journal_mode=WAL")
            self.db.execute("PRAGMA synchronous=NORMAL")
            self.db.executescript(SCHEMA)
            row = self.db.execute("SELECT value FROM meta WHERE key='schema'").fetchone()
        except sqlite3.Error as exc:
            if _is_access(exc):
                raise StateAccessError(f"{self.path}: cannot use the decision log: {exc}",
                                       disk_full=_primary(exc) == "SQLITE_FULL") from None
            raise StateFileError(f"{self.path}: not a decision log ({exc})") from None
        if row is None:
            if not create:
                raise StateFileError(f"{self.path}: not a maggie-hw decision log")
            self.db.execute("INSERT INTO meta VALUES ('schema', ?), ('scenario', ?), ('policy', ?)",
                            (str(SCHEMA_VERSION), scenario_name, policy))
            self.db.commit()
        elif row[0] in {str(v) for v in UPGRADES}:
            self._upgrade_from(int(row[0]))
        elif row[0] != str(SCHEMA_VERSION):
            raise StateFileError(f"{self.path}: decision log schema {row[0]}, expected {SCHEMA_VERSION}")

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
        values = {k: (json.dumps(v) if isinstance(v, (dict, list)) else v) for k, v in row.items()}
        cols = ", ".join(values)
        marks = ", ".join("?" for _ in values)
        try:
            self.db.execute(f"INSERT INTO steps ({cols}) VALUES ({marks})", tuple(values.values()))
            self.db.commit()
        except sqlite3.Error as exc:
            with contextlib.suppress(sqlite3.Error):
                self.db.rollback()
            raise StateWriteError(f"{self.path}: cannot write the decision log: {exc}",
                                  disk_full=_primary(exc) == "SQLITE_FULL") from None

    def forget_updates_from(self, durable: int) -> int:
        """Mark the rows of updates ``durable`` and later (not in the journal); how many."""
        try:
            cur = self.db.execute(
                "UPDATE steps SET reason = reason || ?, update_index = NULL, q_object = NULL, "
                "q_inner = NULL, q_state = NULL, q_after = NULL WHERE update_index >= ?",
                (LOST_UPDATE, durable))
            self.db.commit()
        except sqlite3.Error as exc:
            raise StateAccessError(f"{self.path}: cannot update the decision log: {exc}",
                                   disk_full=_primary(exc) == "SQLITE_FULL") from None
        return cur.rowcount

    def end_s(self) -> float:
        """Robot time at the end of the last step logged (0 for none)."""
        row = self.db.execute("SELECT time_s + duration_s FROM steps ORDER BY id DESC LIMIT 1").fetchone()
        return 0.0 if row is None else float(row[0])

    def rows(self) -> Iterator[dict[str, Any]]:
        cur = self.db.execute("SELECT * FROM steps ORDER BY id")
        names = [d[0] for d in cur.description]
        for r in cur:
            row = dict(zip(names, r))
            for k in ("drives", "drives_after", "motivations", "states", "states_after", "levels",
                      "levels_after", "readings"):
                row[k] = json.loads(row[k])
            yield row

    def close(self) -> None:
        self.db.close()
