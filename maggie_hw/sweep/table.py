"""The results table of a sweep: one CSV file, one row per run and phase, appended as runs finish.

Why it survives a kill at any moment: a run's rows (one per phase) go to the file in a single
``write`` and are fsynced before the next run is counted done, so the file holds whole runs
followed by at most one torn tail. Opening the table again keeps every whole run, cuts the
torn tail off, and tells the sweep which runs are done: a resumed sweep neither redoes nor
loses a finished run. An exclusive lock keeps two sweeps from writing the same file.

Values are written so that they read back exactly: floats by ``repr``, the varied keys' values
as JSON (a list stays a list). The key columns sit between ``seed`` and ``phase``; an empty key
cell means the scenario's own value.

Why each row carries a check (the SHA-256 of its own cells, cut to 16 hex digits): a table is a
file anyone may open in an editor, and a number changed by hand was resumed as done and moved
the report's "best". A row whose check fails, or whose numbers cannot be a run's (a fraction
outside 0..1, a negative count), is not used: its run is left out of ``rows`` and
``done`` — so a resumed sweep runs it again and appends it — and named in ``rejected``, each
time the table is read. The rows stay in the file as they are: nothing is thrown away.
"""

from __future__ import annotations

import contextlib
import csv
import fcntl
import hashlib
import io
import json
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from maggie_hw.decision.schedule import PHASES
from maggie_hw.errors import ConfigError, MaggieError

HEAD = ("run_id", "scenario", "prior", "policy", "seed")
TAIL = ("phase", "hours", "secure_fraction", "wellbeing_mean", "depletions", "decisions",
        "duration_s", "wall_s", "check")
FLOATS = ("hours", "secure_fraction", "wellbeing_mean", "depletions", "decisions", "duration_s",
          "wall_s")


class ResultsError(MaggieError):
    """The results table is not one this sweep can read or continue."""


def columns(keys: Sequence[str]) -> list[str]:
    return [*HEAD, *keys, *TAIL]


@dataclass
class Table:
    """A results table read back: the varied keys and one dict per row, values typed."""

    path: Path
    keys: list[str]
    rows: list[dict[str, Any]]
    good_bytes: int                   # the length of the file's whole runs (a torn tail after)
    rejected: list[str] = field(default_factory=list)   # rows not used, and why (line, run)


def row_check(cells: Sequence[str]) -> str:
    """The check of a row's cells (all of them but the check itself)."""
    return hashlib.sha256("\x1f".join(cells).encode("utf-8")).hexdigest()[:16]


def _implausible(row: dict[str, Any]) -> str | None:
    """Why a row's numbers cannot be those of a run, or None."""
    decisions = row["decisions"]
    if not (math.isfinite(decisions) and decisions >= 0 and decisions == int(decisions)):
        return f"decisions {decisions!r} is not a whole number >= 0"
    if not (math.isfinite(row["depletions"]) and row["depletions"] >= 0
            and row["depletions"] == int(row["depletions"])):
        return f"depletions {row['depletions']!r} is not a whole number >= 0"
    for k in ("hours", "duration_s", "wall_s"):
        if not (math.isfinite(row[k]) and row[k] >= 0):
            return f"{k} {row[k]!r} is not a number >= 0"
    fraction, wellbeing = row["secure_fraction"], row["wellbeing_mean"]
    if decisions == 0:                # a phase with no decision has no fraction or mean
        if not all(math.isnan(x) or math.isfinite(x) for x in (fraction, wellbeing)):
            return "infinite figures"
    elif not (0.0 <= fraction <= 1.0):
        return f"secure_fraction {fraction!r} is outside 0..1"
    elif not math.isfinite(wellbeing):
        return f"wellbeing_mean {wellbeing!r} is not finite"
    return None


def parse(path: Path, data: bytes) -> Table:
    """The whole runs of a results file's bytes; a torn tail is left out (its length tells)."""
    lines = data.split(b"\n")
    if not lines or not lines[0]:
        raise ResultsError(f"{path}: not a sweep's results table (no header)")
    header = next(csv.reader([lines[0].decode("utf-8", "replace")]))
    if tuple(header[:len(HEAD)]) != HEAD or tuple(header[-len(TAIL):]) != TAIL:
        raise ResultsError(f"{path}:1: not a sweep's results table (expected columns "
                           f"{', '.join(HEAD)}, the keys, {', '.join(TAIL)})")
    keys = header[len(HEAD):-len(TAIL)]
    table = Table(path, keys, [], len(lines[0]) + 1)
    offset = table.good_bytes
    group: list[dict[str, Any]] = []
    bad = ""                                                 # why the run in hand is not used
    seen: set[str] = set()
    for number, line in enumerate(lines[1:-1], start=2):    # the last piece has no newline: torn
        offset += len(line) + 1
        try:
            cells = next(csv.reader([line.decode("utf-8")]))
            if len(cells) != len(header):
                raise ValueError(f"{len(cells)} cells, expected {len(header)}")
            row = _typed(dict(zip(header, cells)), keys)
        except (ValueError, UnicodeDecodeError, StopIteration) as exc:
            if number == len(lines) - 1:
                break                                        # a torn last line
            raise ResultsError(f"{path}:{number}: not a row of this table ({exc})") from None
        if group and group[0]["run_id"] != row["run_id"]:
            raise ResultsError(f"{path}:{number}: run {group[0]['run_id']} has no "
                               f"{PHASES[len(group)]} row before the next run's")
        if not bad and row_check(cells[:-1]) != cells[-1]:
            bad = (f"{path}:{number}: run {row['run_id']}'s {row['phase']} row does not match its "
                   "check (edited?)")
        elif not bad and (why := _implausible(row)):
            bad = f"{path}:{number}: run {row['run_id']}'s {row['phase']} row: {why}"
        group.append(row)
        if len(group) == len(PHASES):
            if [r["phase"] for r in group] != list(PHASES):
                raise ResultsError(f"{path}:{number}: run {row['run_id']} has phases "
                                   f"{[r['phase'] for r in group]}, expected {list(PHASES)}")
            if bad:
                table.rejected.append(bad)
            elif row["run_id"] in seen:
                raise ResultsError(f"{path}:{number}: run {row['run_id']} appears twice")
            else:
                seen.add(row["run_id"])
                table.rows.extend(group)
            group, bad = [], ""
            table.good_bytes = offset
    return table


def _typed(row: dict[str, str], keys: Sequence[str]) -> dict[str, Any]:
    out: dict[str, Any] = {k: v for k, v in row.items() if k != "check"}
    out["seed"] = int(row["seed"])
    for k in FLOATS:
        out[k] = float(row[k])
    for k in keys:
        out[k] = None if row[k] == "" else json.loads(row[k])
    if row["phase"] not in PHASES:
        raise ValueError(f"unknown phase {row['phase']!r}")
    return out


def read_table(path: str | Path) -> Table:
    path = Path(path)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such results table") from None
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read: {exc.strerror}") from None
    return parse(path, data)


def format_rows(keys: Sequence[str], run: dict[str, Any], values: Sequence[Any],
                phases: dict[str, dict[str, float]]) -> bytes:
    """The CSV lines of one run: ``run`` holds the head cells, ``phases`` each phase's figures."""
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    key_cells = [json.dumps(v) for v in values] if values else [""] * len(keys)
    for phase in PHASES:
        m = phases[phase]
        cells = [run["run_id"], run["scenario"], run["prior"] or "", run["policy"], str(run["seed"]),
                 *key_cells, phase, *(repr(float(m[k])) for k in FLOATS)]
        writer.writerow([*cells, row_check(cells)])
    return buf.getvalue().encode("utf-8")


# The descriptors of the tables this process holds locked. A worker forked while a table is
# open (the local backend's pool starts its workers on the first run) would hold the lock too:
# a sweep killed with its workers would then lock a resumed sweep out until the last of them
# had died. The workers close them as they start.
_LOCKED: set[int] = set()


def _forget_locks_in_child() -> None:
    for fd in _LOCKED:
        with contextlib.suppress(OSError):
            os.close(fd)
    _LOCKED.clear()


os.register_at_fork(after_in_child=_forget_locks_in_child)


class ResultsTable:
    """The table a running sweep appends to: locked, its torn tail cut off, its whole runs known."""

    def __init__(self, path: str | Path, keys: Sequence[str]) -> None:
        self.path = Path(path)
        self.keys = list(keys)
        self.done: dict[str, dict[str, dict[str, Any]]] = {}   # run -> phase -> its row
        self.repaired = 0                 # bytes of a torn tail cut off on opening
        self.rejected: list[str] = []     # rows not used (their runs are run again), and why
        self._fd = -1

    def __enter__(self) -> ResultsTable:
        try:
            self._fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as exc:
            raise ConfigError(f"{self.path}: cannot open the results table: {exc.strerror}") from None
        try:
            fcntl.flock(self._fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(self._fd)
            raise ConfigError(f"{self.path}: another sweep is writing this results table") from None
        try:
            self._load()
        except BaseException:
            os.close(self._fd)
            raise
        _LOCKED.add(self._fd)
        return self

    def _load(self) -> None:
        size = os.fstat(self._fd).st_size
        buf = io.StringIO()
        csv.writer(buf, lineterminator="\n").writerow(columns(self.keys))
        self._header = buf.getvalue().encode("utf-8")
        if size == 0:
            self._write(self._header)
            return
        data = os.pread(self._fd, size, 0)
        table = parse(self.path, data)
        if table.keys != self.keys:
            raise ResultsError(f"{self.path}: written by a sweep that varied {table.keys or 'nothing'}, "
                               f"not {self.keys}: give another results file (-o)")
        for r in table.rows:
            self.done.setdefault(r["run_id"], {})[r["phase"]] = r
        self.rejected = table.rejected
        if table.good_bytes < size:
            self.repaired = size - table.good_bytes
            os.ftruncate(self._fd, table.good_bytes)
            os.fsync(self._fd)

    def append(self, run: dict[str, Any], values: Sequence[Any],
               phases: dict[str, dict[str, float]]) -> None:
        """One run's rows, durably, in one write."""
        data = format_rows(self.keys, run, values, phases)
        self._write(data)
        self.done[run["run_id"]] = {r["phase"]: r for r in parse(self.path, self._header + data).rows}

    def _write(self, data: bytes) -> None:
        end = os.lseek(self._fd, 0, os.SEEK_END)
        try:
            written = os.write(self._fd, data)
            if written != len(data):
                raise OSError(28, "short write (disk full?)")
            os.fsync(self._fd)
        except OSError as exc:
            with contextlib.suppress(OSError):  # no torn run left behind, when the disk allows
                os.ftruncate(self._fd, end)
            raise ConfigError(f"{self.path}: cannot write the results: {exc.strerror} "
                              "(every run finished so far is kept; run the sweep again to go on)") from None

    def __exit__(self, *exc: object) -> None:
        if self._fd >= 0:
            _LOCKED.discard(self._fd)
            os.close(self._fd)
            self._fd = -1
