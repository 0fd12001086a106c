"""A state directory damaged in one of its past pieces: a rotated decision log that does not
read is set aside and skipped, never what breaks every reader nor what retention removes
first; an archived journal segment changed or missing is said by whoever walks the chain."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import pytest

from maggie_hw.cli import main
from maggie_hw.service.config import Retention
from maggie_hw.service.state import segments
from maggie_hw.service.state.decision_log import DecisionLog
from maggie_hw.service.state.retention import UNREADABLE, Pruner, rotated_logs, state_size, units

from service_helpers import wait_until


@pytest.fixture(scope="module")
def aged(tmp_path_factory) -> Path:
    """A model-based robot's state, in-process and time-scaled, until its decision log was
    rotated three times and its journal cut three times, with plans in its segments."""
    from test_service_abuse import InProcessService

    root = tmp_path_factory.mktemp("aged")
    svc = InProcessService(root, policy="model-based", retention=Retention(max_mb=2.0))
    state = root / "state"
    try:
        assert wait_until(lambda: len(rotated_logs(state)) >= 3 and
                          len(segments.numbered(state, "journal")) >= 3, timeout=300)
    finally:
        assert svc.stop() == 0
    return state


@pytest.fixture
def state(aged, tmp_path) -> Path:
    copy = tmp_path / "state"
    shutil.copytree(aged, copy)
    return copy


def rows_in(path: Path) -> int:
    log = DecisionLog(path, create=False)
    try:
        return sum(1 for _ in log.rows())
    finally:
        log.close()


def test_a_rotated_piece_that_does_not_read_is_skipped_by_readers_and_said(state, tmp_path, capsys):
    """Random bytes in the newest rotated piece: report, export and calibrate exited 2 for the
    whole directory. They read the rest, and say which piece they skipped."""
    pieces = [p for _, p in rotated_logs(state)]
    bad = pieces[-1]
    bad.write_bytes(os.urandom(bad.stat().st_size))
    kept = sum(rows_in(p) for p in [*pieces[:-1], state / "decisions.sqlite"])
    capsys.readouterr()
    assert main(["report", str(state), "--json"]) == 0
    out = capsys.readouterr()
    said = json.loads(out.out)
    assert sum(p["decisions"] for p in said["results"][0]["phases"].values()) == kept
    assert f"skipped: {bad}: " in out.err
    assert main(["export", str(state), "-o", str(tmp_path / "all.mcap"), "--json"]) == 0
    out = capsys.readouterr()
    assert json.loads(out.out)["channels"]["/maggie/step"] == kept and f"skipped: {bad}: " in out.err
    assert main(["calibrate", str(state), "--json"]) == 0
    assert f"skipped: {bad}: " in capsys.readouterr().err
    # named alone, it is what the reader was asked for: an error
    assert main(["report", str(bad)]) == 2


def test_retention_sets_an_unreadable_piece_aside_and_removes_oldest_first(state, capsys):
    """maggied started silently, and its next prune removed the damaged piece — the newest —
    first. It is set aside with one line, never removed nor counted; what retention removes is
    the oldest."""
    oldest = units(state)[0]
    pieces = [p for _, p in rotated_logs(state)]
    pieces[-1].write_bytes(b"not a database" * 100)
    bound = state_size(state) - pieces[-1].stat().st_size - 1     # the oldest must go, no more
    removed = Pruner(state, Retention(max_mb=bound / 1e6)).prune(now_s=0.0)
    err = capsys.readouterr().err
    aside = pieces[-1].with_name(pieces[-1].name + UNREADABLE)
    assert aside.exists() and not pieces[-1].exists()
    assert f"{pieces[-1]}: a rotated decision log that does not read" in err
    assert f"set aside as {aside.name}, which retention never removes; readers skip it" in err
    assert sorted(removed) == sorted(oldest.paths)
    Pruner(state, Retention(max_mb=1e-6)).prune(now_s=0.0)       # everything it may remove
    assert aside.exists() and rotated_logs(state) == []


def test_a_changed_or_missing_archived_segment_is_said_by_readers(state, tmp_path, capsys):
    """A flipped or deleted archived segment dropped plan messages from export unnoticed: the
    chain (each header's SHA-256 of the segment before) is checked as it is walked."""
    archives = [p for _, p in segments.numbered(state, "journal")]
    first, middle = archives[0], archives[1]
    data = bytearray(first.read_bytes())
    at = data.index(b"\n") + 20                   # in its second line
    data[at] = ord("0") if data[at] != ord("0") else ord("1")
    first.write_bytes(bytes(data))
    middle.unlink()
    capsys.readouterr()
    assert main(["export", str(state), "-o", str(tmp_path / "all.mcap"), "--json"]) == 0
    err = capsys.readouterr().err
    assert f"{first}:2: a line that does not read (checksum mismatch)" in err
    assert f"segment {int(middle.name[8:14]) + 1} follows segment {int(first.name[8:14])}" in err
    assert "1 segment(s) between them missing" in err


def test_the_start_says_the_segment_its_live_one_follows_was_changed(state, capsys):
    """The start reads only the live segment; the one it follows is checked against the live
    header's SHA-256 of it, and a change said."""
    from test_service_abuse import InProcessService

    last = segments.numbered(state, "journal")[-1][1]
    with open(last, "ab") as f:
        f.write(b"appended later\n")
    svc = InProcessService(state.parent, policy="model-based", retention=Retention(max_mb=2.0))
    assert svc.stop() == 0
    assert f"{last}: not the segment the live one follows" in capsys.readouterr().err
