"""Durable learning: an append-only journal of every completed update plus periodic snapshots.

Each completed update is one journal line, written, flushed and fsynced before the next
skill starts; a snapshot (the Q-tables as ``.npz``, written atomically: temp file, fsync,
rename, fsync of the directory) lets a restart skip replaying the whole history. On start
the snapshot is loaded and every later journal entry is replayed through the policy's own
update — each replayed value must equal the one logged, so the tables after a restart are
exactly those of replaying every completed update.

Line format: ``<crc32 hex> <json>\\n``. The first line is a header naming the scenario
(digest), the policy and the format version. A last line without its newline is a write
that a crash interrupted — that update never completed — and is cut off with a notice;
any other damage is an error naming the file and line. No pickle anywhere.
"""

from __future__ import annotations

import json
import os
import sys
import zlib
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, BinaryIO

from maggie_hw.decision.agent import Agent, LearningUpdate
from maggie_hw.decision.qtables import load_tables, save_tables
from maggie_hw.errors import StateFileError
from maggie_hw.storage import fsync_dir

JOURNAL = "journal.jsonl"
SNAPSHOT = "qtables.npz"
FORMAT = "maggie-hw-journal"
VERSION = 1


def _line(obj: dict[str, Any]) -> bytes:
    text = json.dumps(obj, separators=(",", ":"), sort_keys=True)
    return f"{zlib.crc32(text.encode()):08x} {text}\n".encode()


def _parse(raw: bytes, path: Path, number: int) -> dict[str, Any]:
    try:
        text = raw.decode()
        crc, body = text.split(" ", 1)
        if int(crc, 16) != zlib.crc32(body.encode()):
            raise ValueError("checksum mismatch")
        return json.loads(body)
    except (UnicodeDecodeError, ValueError) as exc:
        raise StateFileError(f"{path}:{number}: corrupt journal line ({exc})") from None


@dataclass
class Progress:
    """What a restart resumes besides the tables."""

    updates: int = 0
    phase: str = "explore"
    explore_s: float = 0.0        # robot time spent exploring so far (the phase schedule)
    robot_s: float = 0.0          # robot time the service has run, over all its lives


class LearningStore:
    def __init__(self, state_dir: Path, agent: Agent, snapshot_every: int = 100) -> None:
        self.dir = Path(state_dir)
        self.agent = agent
        self.snapshot_every = snapshot_every
        self.journal_path = self.dir / JOURNAL
        self.snapshot_path = self.dir / SNAPSHOT
        self._file: BinaryIO | None = None
        self.progress = Progress()
        self.replayed = 0

    # -- opening ------------------------------------------------------------------------
    def header(self) -> dict[str, Any]:
        s = self.agent.scenario
        return {"kind": "header", "format": FORMAT, "version": VERSION, "scenario": s.name,
                "scenario_digest": s.digest, "policy": self.agent.policy.name}

    def exists(self) -> bool:
        return self.journal_path.exists() or self.snapshot_path.exists()

    def set_aside(self, stamp: str) -> list[Path]:
        """Move existing state files out of the way (``--fresh``): renamed, never deleted."""
        moved = []
        for p in (self.journal_path, self.snapshot_path):
            if p.exists():
                target = p.with_name(f"{p.name}.old-{stamp}")
                p.rename(target)
                moved.append(target)
        if moved:
            fsync_dir(self.dir)
        return moved

    def open(self) -> Progress:
        """Load the snapshot, replay the journal after it, and open the journal for appending."""
        self.dir.mkdir(parents=True, exist_ok=True)
        agent = self.agent
        if agent.policy.tables is None:
            raise StateFileError("the random policy learns nothing; there is no state to keep")
        snap_updates = 0
        if self.snapshot_path.exists():
            head = load_tables(agent.policy.tables, self.snapshot_path)
            if head.get("policy") != agent.policy.name:
                raise StateFileError(f"{self.snapshot_path}: tables of policy {head.get('policy')!r}, "
                                     f"the service runs {agent.policy.name!r}")
            snap_updates = int(head.get("updates", 0))
            self.progress = Progress(snap_updates, head.get("phase", "explore"),
                                     float(head.get("explore_s", 0.0)), float(head.get("robot_s", 0.0)))
        entries = self._read_journal()
        if snap_updates > len(entries):
            raise StateFileError(f"{self.snapshot_path}: holds {snap_updates} updates but the journal "
                                 f"{self.journal_path} only {len(entries)}")
        for entry in entries[snap_updates:]:
            self._replay(entry)
        if len(entries) > snap_updates or (entries and not self.snapshot_path.exists()):
            last = entries[-1]
            self.progress = Progress(len(entries), last["phase_after"], last["explore_s"], last["robot_s"])
        agent.updates = self.progress.updates
        agent.set_phase(self.progress.phase)
        new = not self.journal_path.exists()
        self._file = open(self.journal_path, "ab")   # noqa: SIM115 -- held open until close()
        if new:
            self._file.write(_line(self.header()))
            self._sync()
            fsync_dir(self.dir)
        return self.progress

    def _read_journal(self) -> list[dict[str, Any]]:
        path = self.journal_path
        if not path.exists():
            return []
        data = path.read_bytes()
        if data and not data.endswith(b"\n"):
            cut = data.rfind(b"\n") + 1
            print(f"maggied: {path}: the last line was cut short by a crash; that update never "
                  f"completed and is dropped ({len(data) - cut} bytes)", file=sys.stderr)
            with open(path, "r+b") as f:
                f.truncate(cut)
                f.flush()
                os.fsync(f.fileno())
            data = data[:cut]
        lines = data.split(b"\n")[:-1] if data else []
        if not lines:
            raise StateFileError(f"{path}: empty journal (no header)")
        header = _parse(lines[0], path, 1)
        expected = self.header()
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
        entries: list[dict[str, Any]] = []
        for n, raw in enumerate(lines[1:], start=2):
            entry = _parse(raw, path, n)
            if entry.get("index") != len(entries):
                raise StateFileError(f"{path}:{n}: update {entry.get('index')!r} where "
                                     f"{len(entries)} was expected")
            entries.append(entry)
        return entries

    def _replay(self, e: dict[str, Any]) -> None:
        agent = self.agent
        before, after = agent.policy.learn(e["action"], e["inner"], tuple(e["states"]), e["reward"],
                                           e["inner_next"], tuple(e["states_next"]), e["alpha"],
                                           agent.personality.gamma)
        if before != e["q_before"] or after != e["q_after"]:
            raise StateFileError(f"{self.journal_path}: replaying update {e['index']} gives "
                                 f"{before!r} -> {after!r}, the journal says "
                                 f"{e['q_before']!r} -> {e['q_after']!r}: journal and snapshot disagree")
        self.replayed += 1

    # -- writing ------------------------------------------------------------------------
    def append(self, update: LearningUpdate, phase_after: str, explore_s: float, robot_s: float) -> None:
        """Make ``update`` durable; returns once it is on disk."""
        entry = asdict(update)
        entry.update(phase_after=phase_after, explore_s=explore_s, robot_s=robot_s)
        self._open_file().write(_line(entry))
        self._sync()
        self.progress = Progress(update.index + 1, phase_after, explore_s, robot_s)
        if self.snapshot_every and self.progress.updates % self.snapshot_every == 0:
            self.snapshot()

    def snapshot(self, **changes: Any) -> None:
        """Write the tables and the progress (with ``changes``, e.g. a new phase) atomically."""
        for key, value in changes.items():
            setattr(self.progress, key, value)
        p = self.progress
        tables = self.agent.policy.tables
        if tables is None:
            raise StateFileError(f"policy {self.agent.policy.name!r} keeps no tables to save")
        save_tables(tables, self.snapshot_path,
                    extra={"policy": self.agent.policy.name, "updates": p.updates, "phase": p.phase,
                           "explore_s": p.explore_s, "robot_s": p.robot_s})

    def _open_file(self) -> BinaryIO:
        if self._file is None:
            raise StateFileError(f"{self.journal_path}: the journal is not open")
        return self._file

    def _sync(self) -> None:
        f = self._open_file()
        f.flush()
        os.fsync(f.fileno())

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None
