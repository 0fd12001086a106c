"""Durable learning: an append-only journal of every completed update plus periodic snapshots.

Each completed update is one journal line, written and fsynced before the next skill
starts; a snapshot (the Q-tables as ``.npz``, written atomically: temp file, fsync, rename,
fsync of the directory) lets a restart skip replaying the whole history. On start the
snapshot is loaded (once :mod:`~maggie_hw.service.state.snapshot` has shown it is this run's)
and every later journal entry is replayed through the policy's own update — each replayed
value must equal the one logged, so the tables after a restart are exactly those of
replaying every completed update. The lines' format is ``journal``'s; what a policy keeps,
tables or a plan and its experience, ``learned``'s; the other files ``layout``'s.

Tables loaded into the service (``initial_tables``, ``maggie console load``) are a journal
line too: the file is first copied into the state directory (``loaded-NNNN.npz``, checked,
written atomically), then its line — name, SHA-256, the update count it replaces the tables
at — is made durable, and only then are the live tables replaced. A restart replays the
load exactly where it happened; a crash before its line leaves the tables as they were.
A plan the planning process made is put in the same way (``plan-NNNNNN.npz``, then its line).

A write that fails (disk full, I/O error) leaves the journal as it was before it — the
partial line is cut back — and raises :class:`StateWriteError`; the update stays pending
until :meth:`LearningStore.retry` writes it. No pickle anywhere.
"""
from __future__ import annotations

import hashlib
import logging
from collections.abc import Callable
from dataclasses import asdict
from pathlib import Path
from typing import Any

from maggie_hw.decision.agent import Agent, LearningUpdate
from maggie_hw.decision.model_based import Plan, save_plan
from maggie_hw.errors import StateFileError, StateWriteError
from maggie_hw.service.state import journal as jf
from maggie_hw.service.state import layout as files
from maggie_hw.service.state import segments
from maggie_hw.service.state.journal import Journal
from maggie_hw.service.state.layout import BASE, JOURNAL, SNAPSHOT
from maggie_hw.service.state.learned import LearnedPlan, learned_of
from maggie_hw.service.state.snapshot import (
    LearningProgress,
    SnapshotPlace,
    check_base,
    check_snapshot,
    kept_file,
    read_tables,
)
from maggie_hw.storage import atomic_write_bytes

logger = logging.getLogger(__name__)


class LearningStore:
    def __init__(self, state_dir: Path, agent: Agent, snapshot_every: int = 100,
                 segment_bytes: int = 0) -> None:
        self.dir = Path(state_dir)
        self.agent = agent
        self.snapshot_every = snapshot_every
        self.segment_bytes = segment_bytes      # a segment this long is closed at a snapshot (0: never)
        self.segment = 0                        # the live segment's number
        self._first = 0                         # the update it begins at
        self.journal_path = self.dir / JOURNAL
        self.snapshot_path = self.dir / SNAPSHOT
        self.file = jf.JournalFile(self.journal_path)
        self._base: tuple[str, str] | None = None    # the live segment's base: file, SHA-256
        self.pending: bytes | None = None       # a journal line not yet on disk
        self._pending_progress: LearningProgress | None = None
        self.progress = LearningProgress()
        self.replayed = 0
        self.began = False                      # (open) a state begun now, not one resumed
        self.loads = 0                          # tables loaded over this state's life
        self._lines = 0                         # journal lines after the header, on disk
        self.plans = 0                          # plans swapped in over this state's life
        self.last_plan: dict[str, Any] | None = None    # model-based: the line of the plan in use
        self.last_load: dict[str, Any] | None = None    # the line of the last tables loaded
        self._oldest_plan = 1                   # no plan file before this one is left
        # told each update's index once it is on disk, before any snapshot that follows
        self.on_durable: Callable[[int], None] | None = None

    # -- opening ------------------------------------------------------------------------
    def header(self) -> dict[str, Any]:
        s = self.agent.scenario
        return {"kind": "header", "format": jf.FORMAT, "version": jf.VERSION, "scenario": s.name,
                "scenario_digest": s.digest, "policy": self.agent.policy.name}

    def open(self) -> LearningProgress:
        """Check the journal's live segment and the snapshot (or the segment's base), load and
        replay, and only then repair a torn tail and open the journal for appending. The lines
        a snapshot covers (bound to it by their digest) are parsed only where what they hold is
        not in the snapshot: a start parses the journal's tail since it."""
        agent = self.agent
        self.kept = learned_of(agent)
        journal = self._read_journal()
        self.began = journal is None                # a state begun now, not one resumed
        if journal is None:
            segments.refuse_a_lost_live_segment(self.dir, self.journal_path)
        if journal is not None and journal.header.get("segment"):
            self._begin_segment(journal.header)
            segments.check_link(self.dir, journal.header)
        snap_lines, from_snapshot, marks = self._open_snapshot(journal)
        planned = self.kept.kind == "plan"
        covered: list[dict[str, Any]] = []         # the lines the snapshot covers, where parsed
        entries: list[dict[str, Any]] = []         # the lines after it
        if journal is not None and marks is not None and self.kept.recalled:
            entries = journal.entries(snap_lines, self.progress.updates)
            self.plans, self.loads = int(marks["plans"]), int(marks["loads"])
            self.last_plan, self.last_load = marks["last_plan"], marks["last_load"]
        elif journal is not None:                  # an older snapshot: what they taught is not in it
            every = journal.entries()
            covered, entries = every[:snap_lines], every[snap_lines:]
        for entry in covered:
            if entry.get("kind") not in jf.MARKS:
                self.kept.covered(entry)
            self._note_mark(entry)
        self.loads += sum(1 for e in covered if e.get("kind") == "load")
        self.plans += sum(1 for e in covered if e.get("kind") == "plan")
        in_use = None                   # model-based: the last plan or load after the snapshot
        for entry in entries:
            kind = entry.get("kind")
            if kind in jf.MARKS and planned:
                in_use = entry          # only the last one decides the plan in use
            elif kind == "load":
                self._replay_load(entry)
            elif kind != "plan":
                self.kept.replay(entry, self.journal_path)
                self.replayed += 1
            self._note_mark(entry)
        if in_use is not None:
            self._replay_plan(in_use)
        if entries or (journal is not None and journal.count and not from_snapshot):
            last = (covered + entries)[-1]
            first = self.progress.updates if from_snapshot else self._first + jf.updates_in(covered)
            self.progress = LearningProgress(first + jf.updates_in(entries), last["phase_after"],
                                             last["explore_s"], last["robot_s"],
                                             max([self.progress.steps, *jf.steps_in(entries)]))
        self.loads += sum(1 for e in entries if e.get("kind") == "load")
        self.plans += sum(1 for e in entries if e.get("kind") == "plan")
        self._lines = 0 if journal is None else journal.count
        agent.updates = self.progress.updates
        agent.set_phase(self.progress.phase)
        files.clean_orphans(self.dir, self.plans, self.loads)
        segments.clean_rotation(self.dir, self.segment)
        self.file.open(journal, self.header())
        return self.progress

    def _begin_segment(self, header: dict[str, Any]) -> None:
        """Where the live segment begins: its number, update count, progress, and the plans
        and loads before it (what its header carries)."""
        try:
            self.segment = int(header["segment"])
            self.progress = LearningProgress(**header["progress"])
            self._first = self.progress.updates
            self.plans, self.loads = int(header["plans"]), int(header["loads"])
            self.last_plan, self.last_load = header["last_plan"], header["last_load"]
            self._base = header["base"]["file"], str(header["base"]["sha256"])
        except (KeyError, TypeError, ValueError) as exc:
            raise StateFileError(f"{self.journal_path}:1: a segment's header that does not read "
                                 f"({type(exc).__name__}: {exc})") from None
        if self._base[0] != BASE.format(self.segment):
            raise StateFileError(f"{self.journal_path}:1: segment {self.segment} begins from "
                                 f"{self._base[0]!r}, expected {BASE.format(self.segment)!r}")

    def _load_base(self) -> None:
        """What had been learned when the live segment began, from its base (its SHA-256 as
        the header says)."""
        assert self._base is not None
        path = check_base(self.dir, *self._base, self.journal_path)
        self.kept.load_snapshot(path)

    def _open_snapshot(self, journal: Journal | None) -> tuple[int, bool, dict[str, Any] | None]:
        """Load the snapshot if there is one that belongs to the live segment: (its entries it
        covers, whether it was used, the plans and loads it says came before — None in an
        older snapshot, which does not) — else, in a segment after the first, the segment's
        base. A snapshot's tables must be those it was written with, bound to the digest of
        the segment's prefix it covers; a plan's snapshot that cannot be used is rebuilt from
        the journal (the segment's experience records, from its base), tables never are."""
        agent = self.agent
        if not self.snapshot_path.exists():
            return self._from_base()
        try:
            head = self.kept.load_snapshot(self.snapshot_path)
        except StateFileError as exc:
            if self.kept.kind != "plan":
                raise
            self._rebuild(f"{exc}")
            return self._from_base()
        if head.get("policy") != agent.policy.name:
            raise StateFileError(f"{self.snapshot_path}: tables of policy {head.get('policy')!r}, "
                                 f"the service runs {agent.policy.name!r}")
        covered = check_snapshot(head, SnapshotPlace(self.snapshot_path, self.journal_path, self.segment,
                                                     self._first), journal, self.kept.digest)
        if covered is None:
            if head.get("journal_sha256") is None or head.get("tables_sha256") is None:
                self.kept.reset()           # an older snapshot: the journal alone is trusted
            return self._from_base()
        snap_updates, snap_lines = covered
        self.progress = LearningProgress(snap_updates, head.get("phase", "explore"),
                                         float(head.get("explore_s", 0.0)), float(head.get("robot_s", 0.0)),
                                         int(head.get("steps", self.progress.steps)))
        return snap_lines, True, head.get("marks")

    def _from_base(self) -> tuple[int, bool, None]:
        """No snapshot of the live segment: in a segment after the first, its base (the header
        gave the progress); in the first, the initial tables."""
        if self.segment:
            self._load_base()
        return 0, False, None

    def _rebuild(self, why: str, plan_only: bool = False) -> None:
        """model-based: the plan in use cannot be read back (``plan_only``: its file; else the
        snapshot); the service makes one again from what the experience records the journal
        holds showed (nothing lived is lost)."""
        logger.warning(f"{why}; the plan is rebuilt from the journal's experience records")
        self.kept.reset(plan_only)

    def _note_mark(self, entry: dict[str, Any]) -> None:
        """The status's memory of the last load and of the plan in use, over restarts."""
        kind = entry.get("kind")
        if kind == "load":
            self.last_load = entry
        if kind in jf.MARKS and self.kept.kind == "plan":
            self.last_plan = entry

    def _read_journal(self) -> Journal | None:
        return jf.read_journal(self.journal_path, self.header(), self.snapshot_path.exists())

    def _replay_load(self, e: dict[str, Any]) -> None:
        """The tables a load replaced the live ones with, from its copy in the state directory."""
        self.kept.apply(self.kept.check(*kept_file(self.dir, e, "tables loaded")))

    def _replay_plan(self, e: dict[str, Any]) -> None:
        """The plan in use from the last plan or load line: its file in the state directory;
        one that cannot be read (or is not the journaled one) is made again."""
        what = "tables loaded" if e.get("kind") == "load" else "plan swapped in"
        try:
            self.kept.apply(self.kept.check(*kept_file(self.dir, e, what)))
        except StateFileError as exc:
            self._rebuild(str(exc), plan_only=True)

    # -- loading tables into the running service -----------------------------------------------
    def check_load(self, source: Path, fd: int | None = None) -> tuple[bytes, Any]:
        """Read a tables file for this service once (bounded, a regular file) and check it
        (its scenario, or one of the same structure; its kind); returns the bytes read and
        the tables they hold, applying nothing: the bytes kept are the bytes applied. ``fd``:
        the file already open (the operator's console opened it), ``source`` its name."""
        data = read_tables(source, fd, self.kept.kind == "plan")
        return data, self.kept.check(source, data)

    def load(self, data: bytes, scratch: Any, source: str) -> str:
        """Replace the live tables by ``scratch`` (from ``check_load``): the copy first, then
        its journal line, then the tables, then a snapshot. Returns the copy's name."""
        if self.pending is not None:
            raise StateWriteError(f"{self.journal_path}: update {self.progress.updates} is still "
                                  "pending; no load before it is written", disk_full=False)
        name = files.LOADED.format(self.loads + 1)
        try:
            atomic_write_bytes(self.dir / name, data, mode=files.STATE_MODE)
        except OSError as exc:
            raise jf.write_failure(self.dir / name, "the loaded tables", exc) from None
        p = self.progress
        entry = {"kind": "load", "at": p.updates, "file": name, "source": source,
                 "sha256": hashlib.sha256(data).hexdigest(), "phase_after": p.phase,
                 "explore_s": p.explore_s, "robot_s": p.robot_s}
        self.file.write(jf.journal_line(entry))
        self.loads += 1
        self._lines += 1
        self.kept.apply(scratch)
        self._note_mark(entry)
        self.try_snapshot()
        return name

    def swap_plan(self, plan: Plan, made_from: int, seconds: float,
                  estimates: list[dict[str, Any]]) -> dict[str, Any]:
        """Put a plan from the planning process in use, between two skills: its file first,
        then its journal line, and only then the plan. Returns the line (the status shows it)."""
        if self.pending is not None:
            raise StateWriteError(f"{self.journal_path}: update {self.progress.updates} is still "
                                  "pending; no plan before it is written", disk_full=False)
        name = files.PLANNED.format(self.plans + 1)
        kept = self.kept
        assert isinstance(kept, LearnedPlan)
        plan.version = self.plans + 1
        try:
            save_plan(plan, kept.scenario, kept.actions, self.dir / name, mode=files.STATE_MODE)
            data = (self.dir / name).read_bytes()
        except OSError as exc:
            raise jf.write_failure(self.dir / name, "the plan", exc) from None
        p = self.progress
        entry = {"kind": "plan", "at": p.updates, "file": name, "sha256": hashlib.sha256(data).hexdigest(),
                 "version": plan.version, "made_from": made_from, "seconds": seconds,
                 "estimates": estimates, "phase_after": p.phase, "explore_s": p.explore_s,
                 "robot_s": p.robot_s}
        self.file.write(jf.journal_line(entry))
        self.plans += 1
        self._lines += 1
        kept.apply(plan)
        self._note_mark(entry)
        return entry

    # -- writing ------------------------------------------------------------------------
    def append(self, update: LearningUpdate, phase_after: str, explore_s: float, robot_s: float,
               step: int = 0) -> None:
        """Make ``update`` durable (``step``: the decision log's row of the step that made it);
        returns once it is on disk. On a failed write the update is pending (see ``retry``) and
        StateWriteError is raised."""
        if self.pending is not None:
            raise StateWriteError(f"{self.journal_path}: update {self.progress.updates} is still "
                                  "pending", disk_full=False)
        entry = asdict(update)
        entry.update(phase_after=phase_after, explore_s=explore_s, robot_s=robot_s,
                     **({"step": step} if step else {}), **self.kept.step_extra(update.index))
        self.pending = jf.journal_line(entry)
        self._pending_progress = LearningProgress(update.index + 1, phase_after, explore_s, robot_s,
                                                  max(step, self.progress.steps))
        self.retry()

    def retry(self) -> None:
        """Write the pending update, if any (raises StateWriteError if it still cannot be)."""
        if self.pending is None or self._pending_progress is None:
            return
        self.file.write(self.pending)
        self._lines += 1
        self.pending = None
        self.progress, self._pending_progress = self._pending_progress, None
        if self.on_durable is not None:
            self.on_durable(self.progress.updates - 1)
        if self.snapshot_every and self.progress.updates % self.snapshot_every == 0:
            self.try_snapshot()

    def snapshot(self, **changes: Any) -> None:
        """Write the tables and the progress (with ``changes``, e.g. a new phase) atomically.
        Skipped while an update is pending: the tables would be ahead of the journal."""
        for key, value in changes.items():
            setattr(self.progress, key, value)
            if self._pending_progress is not None:
                setattr(self._pending_progress, key, value)
        if self.pending is not None:
            return
        digest = self.file.sha.hexdigest()
        try:
            self.kept.save_snapshot(self.snapshot_path, {
                **self._progress_head(), "segment": self.segment, "journal_lines": self._lines,
                "journal_sha256": digest, "tables_sha256": self.kept.digest(digest),
                "marks": self._marks()})
        except OSError as exc:
            raise jf.write_failure(self.snapshot_path, "the snapshot", exc) from None
        self._oldest_plan = files.prune_plans(self.dir, self._oldest_plan, self.plans)
        if self.segment_bytes and self.file.size >= self.segment_bytes:
            self._rotate()

    def _marks(self) -> dict[str, Any]:
        """The plans and loads so far and the last of each: what a start needs of the lines a
        snapshot or a base covers (carried, so that they need not be read again)."""
        return {"plans": self.plans, "loads": self.loads, "last_plan": self.last_plan,
                "last_load": self.last_load}

    def _progress_head(self) -> dict[str, Any]:
        p = self.progress
        return {"policy": self.agent.policy.name, "updates": p.updates, "phase": p.phase,
                "explore_s": p.explore_s, "robot_s": p.robot_s, "steps": p.steps}

    def _rotate(self) -> None:
        """Close the live segment and begin the next (``segments``: its base, the archive name,
        the new header over the live name — the commit), then its snapshot. One that cannot be
        done is a warning: the live segment goes on, and the next snapshot tries again."""
        k = self.segment + 1
        base = self.dir / BASE.format(k)
        try:
            self.kept.save_snapshot(base, {**self._progress_head(), "segment": k})
            base_sha = hashlib.sha256(base.read_bytes()).hexdigest()
            segments.link_archive(self.dir, self.segment)
        except OSError as exc:
            logger.warning(f"the journal's segment {self.segment} is not closed: cannot write "
                           f"{base}: {exc.strerror or exc}; it goes on")
            return
        try:
            self.file.replace(jf.journal_line(segments.segment_header(
                self.header(), k, self.file.sha.hexdigest(), base_sha,
                {"progress": asdict(self.progress), **self._marks()})))
        except StateWriteError as exc:
            logger.warning(f"the journal's segment {self.segment} is not closed: {exc}; it goes on")
            return
        self.segment, self._first, self._lines = k, self.progress.updates, 0
        self.snapshot()

    def try_snapshot(self, **changes: Any) -> bool:
        """A snapshot; one that cannot be written is a warning: the journal holds it all and
        the next snapshot tries again."""
        try:
            self.snapshot(**changes)
            return True
        except StateWriteError as exc:
            logger.warning(f"snapshot not written: {exc}; the journal holds every update")
            return False

    def close(self) -> None:
        self.file.close()
