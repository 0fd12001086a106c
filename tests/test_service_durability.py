"""Durable learning: SIGKILL at random moments loses no completed update, and restarts resume
exactly; bad state files are clear errors that overwrite nothing."""

import contextlib
import json
import os
import random
import signal
import time
import zlib

import numpy as np
import pytest

from service_helpers import (
    Daemon,
    check_replay,
    durable_indices,
    durable_updates,
    journal_entries,
    resumed_at,
    run_to_end,
    write_config,
)

KILLS = 10                  # at random moments, in the default suite
SNAPSHOT_KILLS = 3          # aimed at snapshot writes, in the default suite
SLOW_KILLS, SLOW_SNAPSHOT_KILLS = 100, 20   # pytest -m slow: each snapshot kill confirmed


def live_segment(journal):
    return json.loads(journal.read_bytes().split(b"\n")[0].decode().split(" ", 1)[1]).get("segment", 0)


def orphans(state_dir):
    """The temp files of a snapshot, of a segment's base and of the next segment's header."""
    return sorted([*state_dir.glob(".qtables.npz.*.tmp"), *state_dir.glob(".base-*.tmp"),
                   *state_dir.glob(".journal.jsonl.next-*.tmp")])


def kill_during_snapshot(d, state_dir, ceiling_s=0.2):
    """SIGKILL the moment a snapshot's temp file exists (the service prints "durable N" just
    before it snapshots). True if the kill left the temp file behind: it landed mid-write."""
    d.wait_for("durable ")
    end = time.monotonic() + ceiling_s
    while not orphans(state_dir) and time.monotonic() < end:
        pass
    d.kill()
    return bool(orphans(state_dir))


def kill_and_restart(lab, tmp_path, kills, snapshot_kills, require_snapshot_hits=False):
    """Lives of the service ended by SIGKILL — at random moments, then aimed at snapshot
    writes — each restart resuming where the durable updates end; then a clean end and the
    replay check. Returns (resumed points, snapshot kills that landed mid-write)."""
    config = write_config(tmp_path, snapshot_every="7")
    # journal segments of a few KB and decision logs of ten: kills land in rotations too
    config.write_text(config.read_text() + "\n[maggied.retention]\nmax_mb = 0.25\n")
    state_dir = tmp_path / "state"
    journal = state_dir / "journal.jsonl"
    rng = random.Random(20261213)
    last_durable = -1
    resumed = []
    waited = 0
    hits = attempts = 0

    def start():
        d = Daemon(config, "--print-updates")
        first = d.wait_for("maggied ")
        at = resumed_at(first)
        # nothing that was reported durable before the kill is missing after it
        assert at >= last_durable + 1, (at, last_durable)
        if journal.exists():
            assert at == durable_updates(journal)
        resumed.append(at)
        d.wait_for("maggied: ready")
        assert not orphans(state_dir)            # a snapshot a kill interrupted is cleaned up
        return d, at

    def after_kill(d, at):
        nonlocal last_durable
        seen = durable_indices(d.drain())
        if seen:
            assert seen == list(range(seen[0], seen[-1] + 1)) and seen[0] == at
            last_durable = seen[-1]

    for _ in range(kills):
        d, at = start()
        # a random moment: after a random number of durable updates, then a random delay
        # (so the kill lands anywhere in a step: skill, update, journal write, snapshot)
        k = rng.randint(1, 4)
        waited += k
        for _ in range(k):
            d.wait_for("durable ")
        time.sleep(rng.uniform(0.0, 0.05))
        d.kill()
        after_kill(d, at)
    config.write_text(config.read_text().replace("snapshot_every = 7", "snapshot_every = 1"))
    while (hits < snapshot_kills if require_snapshot_hits else attempts < snapshot_kills):
        assert attempts < 20 * max(snapshot_kills, 1), f"only {hits} of {attempts} kills mid-snapshot"
        d, at = start()
        attempts += 1
        waited += 1
        hits += kill_during_snapshot(d, state_dir)
        after_kill(d, at)
    # the last life ends cleanly, and the service went on learning across all of them
    d, _ = start()
    d.wait_for("durable ")
    assert d.terminate() == 0
    entries = check_replay(lab, state_dir)
    assert live_segment(journal) >= 1                       # the journal was cut, under the kills
    # (the oldest segments may be gone by retention: the count is the last update's index)
    assert entries[-1]["index"] + 1 >= waited + 1 and resumed == sorted(resumed) and resumed[-1] > resumed[1]
    # the schedule resumed too: alpha follows the update count across every restart
    from maggie_hw.decision.schedule import explore_alpha
    for e in entries:
        if e["phase"] == "explore":
            assert e["alpha"] == explore_alpha(e["index"], lab.personality.explore)
    return resumed, hits, attempts


def test_sigkill_at_random_moments_loses_no_completed_update(lab, tmp_path):
    kill_and_restart(lab, tmp_path, KILLS, SNAPSHOT_KILLS)


@pytest.mark.slow
@pytest.mark.timeout(3600)
def test_sigkill_100_random_and_20_mid_snapshot(lab, tmp_path):
    """``pytest -m slow``: the README's figure."""
    resumed, hits, attempts = kill_and_restart(lab, tmp_path, SLOW_KILLS, SLOW_SNAPSHOT_KILLS,
                                               require_snapshot_hits=True)
    print(f"\n{SLOW_KILLS} random SIGKILLs and {hits} mid-snapshot ({attempts} aimed), "
          f"{len(resumed)} restarts: nothing durable lost, tables equal to the journal's replay")


def files(directory):
    """The state files (the lock names whoever last held it: not state)."""
    return {p.name: p.read_bytes() for p in sorted(directory.iterdir())
            if p.is_file() and p.name != "maggied.lock"}


def refuse(config, directory, *expected):
    before = files(directory)
    done = run_to_end(config, "--hours", "0.4")
    assert done.returncode == 2
    for text in expected:
        assert text in done.stderr, done.stderr
    assert "--fresh" in done.stderr
    assert files(directory) == before                         # nothing overwritten
    return done.stderr


def test_truncated_snapshot(state):
    config, d = state
    snap = d / "qtables.npz"
    snap.write_bytes(snap.read_bytes()[:200])
    refuse(config, d, str(snap), "not a readable Q-table file")


def test_corrupt_journal_line(state):
    config, d = state
    j = d / "journal.jsonl"
    lines = j.read_bytes().split(b"\n")
    lines[3] = lines[3].replace(b'"reward":', b'"reword":', 1)
    j.write_bytes(b"\n".join(lines))
    refuse(config, d, f"{j}:4", "corrupt journal line")


def test_foreign_journal(state, tmp_path):
    config, d = state
    # the same lab with another personality is another scenario: its tables do not apply
    other = write_config(tmp_path)
    other.write_text(other.read_text() + "\n[personality.explore]\nhours = 5.0\n")
    before = files(d)
    done = run_to_end(other, "--hours", "0.4")
    assert done.returncode == 2, done.stderr
    assert "written for scenario 'lab'" in done.stderr or "journal of scenario 'lab'" in done.stderr
    assert files(d) == before


def test_not_a_journal(state):
    config, d = state
    (d / "qtables.npz").unlink()
    (d / "journal.jsonl").write_bytes(b"hello, this is not a journal\n")
    refuse(config, d, "journal.jsonl:1", "corrupt journal line")


@pytest.mark.parametrize("snapshot", ["missing", "corrupt"])
def test_a_lost_live_segment_is_refused_never_started_over(state, snapshot):
    """``rm journal.jsonl`` and a missing or corrupt snapshot on an aged state: rc 0, "a new
    state", bases 131–134 removed as "a rotation a crash interrupted", 13,490 updates
    forgotten. What only a journal that lived leaves — an archived segment, a base — is there:
    refused, nothing touched."""
    config, d = state
    (d / "journal-000000.jsonl").write_bytes((d / "journal.jsonl").read_bytes())   # as a rotation
    (d / "base-000001.npz").write_bytes((d / "qtables.npz").read_bytes())          # leaves them
    (d / "journal.jsonl").unlink()
    if snapshot == "missing":
        (d / "qtables.npz").unlink()
    else:
        (d / "qtables.npz").write_bytes(b"\x00" * 64)
    err = refuse(config, d, "journal.jsonl: missing", "1 archived segment(s) and 1 base(s)",
                 "nothing is started over on a damaged state")
    assert "Traceback" not in err and err.count("\n") <= 2


def test_a_decision_log_whose_journal_was_lost_is_not_written_into(state):
    """The journal and its snapshot gone, the decision log left: the new run wrote into the
    old log. Refused, nothing touched."""
    config, d = state
    (d / "journal.jsonl").unlink()
    (d / "qtables.npz").unlink()
    refuse(config, d, "decisions.sqlite: the decision log of a run that lived", "no journal")


def test_fresh_flag_keeps_the_old_state_aside(state):
    config, d = state
    (d / "journal.jsonl").write_bytes(b"garbage\n")
    done = run_to_end(config, "--hours", "0.1", "--fresh")
    assert done.returncode == 0, done.stderr
    assert "a new state" in done.stdout and "resumed at" not in done.stdout
    kept = [p for p in d.iterdir() if p.name.startswith("journal.jsonl.old-")]
    assert len(kept) == 1 and kept[0].read_bytes() == b"garbage\n"


def test_fresh_sets_the_old_decision_log_aside_too(state, tmp_path):
    """``--fresh`` kept the old decision log: the new run's rows were appended to it with robot
    time from 0 again, its metadata still named the old scenario, the old rows were marked
    lost in a crash there never was, and report mixed the two runs. Now the old log is set
    aside whole (its WAL files with it, still openable) and the new one holds the new run."""
    from maggie_hw.service.state.decision_log import DecisionLog
    config, d = state
    before = DecisionLog(d / "decisions.sqlite", create=False)
    try:
        old_rows = list(before.rows())
    finally:
        before.close()
    other = write_config(tmp_path, scenario='"lab_field"')
    done = run_to_end(other, "--hours", "0.1", "--fresh")
    assert done.returncode == 0, done.stderr
    aside = [p for p in d.iterdir() if p.name.startswith("decisions.sqlite.old-")
             and not p.name.endswith(("-wal", "-shm"))]
    assert len(aside) == 1 and "decisions.sqlite.old-" in done.stdout
    kept = DecisionLog(aside[0], create=False)
    try:
        assert list(kept.rows()) == old_rows and kept.scenario == "lab"    # untouched: no row marked lost
    finally:
        kept.close()
    new = DecisionLog(d / "decisions.sqlite", create=False)
    try:
        rows = list(new.rows())
        assert rows and rows[0]["id"] == 1 and rows[0]["time_s"] < old_rows[-1]["time_s"]
        assert all("lost in a crash" not in r["reason"] for r in rows)
        assert new.scenario == "lab_field"
    finally:
        new.close()


def test_a_complete_last_line_without_its_newline_is_kept(lab, state, maggied):
    """Its CRC holds: the update completed, only the newline is missing. With the snapshot
    covering it, dropping it would leave a journal shorter than the snapshot, for good."""
    config, d = state
    journal = d / "journal.jsonl"
    data = journal.read_bytes()
    updates = data.count(b"\n") - 1
    journal.write_bytes(data[:-1])
    done = maggied("--config", config, "--hours", "0.4")
    assert done.returncode == 0, done.stderr
    assert f"resumed at update {updates} " in done.stdout and "lacked its newline" in done.stderr
    assert len(check_replay(lab, d)) > updates


def test_a_torn_tail_is_cut_only_after_the_whole_journal_is_checked(state, maggied):
    """A foreign journal (another scenario's header) with a partial last line: refused, and
    not one byte shorter."""
    config, d = state
    journal = d / "journal.jsonl"
    lines = journal.read_bytes().split(b"\n")
    header = json.loads(lines[0].split(b" ", 1)[1])
    header["scenario_digest"] = "0" * 64
    body = json.dumps(header, separators=(",", ":"), sort_keys=True)
    lines[0] = f"{zlib.crc32(body.encode()):08x} {body}".encode()
    journal.write_bytes(b"\n".join(lines) + b'0badc0de {"index": ')
    before = files(d)
    done = maggied("--config", config, "--hours", "0.4")
    assert done.returncode == 2 and "journal of scenario" in done.stderr
    assert files(d) == before


def test_a_snapshot_of_another_run_is_refused(state, tmp_path, maggied):
    """Another run's tables, their update and line counts set to this run's: the journal
    digest they carry is not this journal's. (With the other run's line count, its length
    decided which check refused them: how many skills a time-scaled run fits in its robot
    time is the machine's.)"""
    config, d = state
    other_dir = tmp_path / "other"
    other_dir.mkdir()
    other = write_config(other_dir, seed="6")
    assert maggied("--config", other, "--hours", "0.3").returncode == 0
    mine = load_header(d / "qtables.npz")
    with np.load(other_dir / "state" / "qtables.npz") as npz:
        arrays = {k: npz[k] for k in npz.files}
    theirs = json.loads(arrays["header"].tobytes())
    theirs["updates"], theirs["journal_lines"] = mine["updates"], mine["journal_lines"]
    arrays["header"] = np.frombuffer(json.dumps(theirs).encode(), dtype=np.uint8)
    with open(d / "qtables.npz", "wb") as f:
        np.savez(f, **arrays)
    refuse_here = maggied("--config", config, "--hours", "0.4")
    assert refuse_here.returncode == 2
    assert "not those of the journal" in refuse_here.stderr and "--fresh" in refuse_here.stderr


def load_header(path):
    with np.load(path) as npz:
        return json.loads(npz["header"].tobytes())


def test_an_orphan_snapshot_temp_file_is_cleaned(state, maggied):
    config, d = state
    orphan = d / ".qtables.npz.k1ll3d.tmp"
    orphan.write_bytes(b"half a snapshot")
    done = maggied("--config", config, "--hours", "0.4")
    assert done.returncode == 0 and not orphan.exists() and str(orphan) in done.stderr


def test_a_step_whose_update_a_crash_kept_from_the_journal_is_marked(lab, state, maggied):
    """The row is written before the update's journal line: a kill between them leaves a row
    naming update N with no update N on disk. The restart marks it, and the next update N
    is the only one of that index."""
    config, d = state
    journal = d / "journal.jsonl"
    (d / "qtables.npz").unlink()
    lines = journal.read_bytes().split(b"\n")
    journal.write_bytes(b"\n".join(lines[:-2]) + b"\n")     # the last update never made it
    kept = len(lines) - 3
    done = maggied("--config", config, "--hours", "0.4")
    assert done.returncode == 0, done.stderr
    assert f"resumed at update {kept} " in done.stdout and "marked so" in done.stderr
    check_replay(lab, d)                          # one row per update, none left over
    from maggie_hw.service.state.decision_log import LOST_UPDATE, DecisionLog
    log = DecisionLog(d / "decisions.sqlite", create=False)
    try:
        assert sum(r["reason"].endswith(LOST_UPDATE) for r in log.rows()) == 1
    finally:
        log.close()


def test_updates_the_journal_lost_are_said_as_lost_not_blamed_on_a_crash(state, maggied):
    """The last 46 complete journal lines removed: "46 step(s) whose update a crash kept from
    the journal are marked so". A crash loses one update at most; more are lost, and said so."""
    from maggie_hw.service.state.decision_log import LOST_FROM_JOURNAL, DecisionLog
    config, d = state
    journal = d / "journal.jsonl"
    (d / "qtables.npz").unlink()
    lines = journal.read_bytes().split(b"\n")
    journal.write_bytes(b"\n".join(lines[:-6]) + b"\n")      # 5 complete lines gone
    done = maggied("--config", config, "--hours", "0.1")
    assert done.returncode == 0, done.stderr
    assert "5 updates the decision log holds are missing from the journal" in done.stderr
    assert "a crash kept" not in done.stderr
    log = DecisionLog(d / "decisions.sqlite", create=False)
    try:
        assert sum(r["reason"].endswith(LOST_FROM_JOURNAL) for r in log.rows()) == 5
    finally:
        log.close()


def test_steps_the_decision_log_lost_are_said(state, maggied):
    """Half of the log's write-ahead log cut: 524 rows became 489, no line; the log and its
    WAL deleted: no line. The journal says which updates were made: a log behind it, or begun
    anew, is said. Either way its row ids go on from past the last row the journal says was
    written (they started again at 1 in the same log)."""
    import sqlite3
    config, d = state
    db = sqlite3.connect(d / "decisions.sqlite")
    last = db.execute("SELECT MAX(update_index) FROM steps").fetchone()[0]
    top = db.execute("SELECT id FROM steps WHERE update_index = ?", (last,)).fetchone()[0]
    cut = db.execute("SELECT id FROM steps WHERE update_index = ?", (last - 4,)).fetchone()[0]
    db.execute("DELETE FROM steps WHERE id > ?", (cut,))          # the tail, as a WAL cut would
    db.commit()
    db.close()
    done = maggied("--config", config, "--hours", "0.05")
    assert done.returncode == 0, done.stderr
    assert f"its steps end at update {last - 4}, the journal's at {last}: the rows of 4 learning steps" \
        f" are lost (its write-ahead log cut or deleted?); its rows go on from {top + 1}" in done.stderr
    with contextlib.closing(sqlite3.connect(d / "decisions.sqlite")) as db:
        # no id of a lost row stands for a new step
        assert db.execute("SELECT MIN(id) FROM steps WHERE id > ?", (cut,)).fetchone()[0] == top + 1
        last = db.execute("SELECT MAX(update_index) FROM steps").fetchone()[0]
        top = db.execute("SELECT id FROM steps WHERE update_index = ?", (last,)).fetchone()[0]
    for p in d.glob("decisions.sqlite*"):
        p.unlink()
    done = maggied("--config", config, "--hours", "0.05")
    assert done.returncode == 0, done.stderr
    assert "decisions.sqlite: begun anew while the journal holds" in done.stderr
    assert f"its rows go on from {top + 1}" in done.stderr
    with contextlib.closing(sqlite3.connect(d / "decisions.sqlite")) as db:
        assert db.execute("SELECT MIN(id) FROM steps").fetchone()[0] == top + 1


@pytest.mark.parametrize("text, message", [
    ('[maggied]\nhardwre = "sim"\n', "maggied.hardwre: unknown key"),
    ('[maggied]\nhardware = "fpga"\n', "maggied.hardware: expected one of can, sim"),
    ('[maggied]\ntime_scale = -1\n', "maggied.time_scale: expected a number > 0"),
    ('[maggied]\nsnapshot_every = "often"\n', "maggied.snapshot_every: expected a whole number"),
    ('[maggied\n', "not valid TOML"),
    ('[maggied]\nhardware = "can"\ntime_scale = 10\n', "needs the simulated hardware"),
    ('[maggied]\nhardware = "sim"\n[personality]\ngamma = 1.5\n', "personality.gamma"),
])
def test_bad_configs(tmp_path, text, message):
    cfg = tmp_path / "bad.toml"
    cfg.write_text(text + f'state_dir = "{tmp_path / "s"}"\n' if text.startswith("[maggied]\n") and
                   "personality" not in text else text)
    done = run_to_end(cfg)
    assert done.returncode == 2
    assert message in done.stderr and str(cfg) in done.stderr, done.stderr
    assert not (tmp_path / "s" / "journal.jsonl").exists()


def test_missing_config(tmp_path):
    done = run_to_end(tmp_path / "nope.toml")
    assert done.returncode == 2 and "no such configuration file" in done.stderr


# -- model-based: plans swapped in, a planning process of its own --------------------------
PLANNED_KILLS, SWAP_KILLS, CHILD_KILLS = 3, 2, 1            # in the default suite
SLOW_PLANNED = (100, 20, 10)                                # pytest -m slow: the README's figure


def plan_in_journal(journal):
    """The version of the last plan line of a journal (None before any), as a restart sees it:
    its live segment's last, or the one its header carries from the segments before."""
    if not journal.exists():
        return None
    plans = [e for e in journal_entries(journal) if e.get("kind") == "plan"]
    header = json.loads(journal.read_bytes().split(b"\n")[0].decode().split(" ", 1)[1])
    carried = header.get("last_plan")
    return plans[-1]["version"] if plans else carried["version"] if carried else None


def wait_for_swap(d):
    """The line saying a plan was swapped in: however many updates the planning process takes
    on this machine (a plan's wall time against the robot's scaled one is the machine's speed),
    bounded only by ``wait_for``'s guard against a hang."""
    while True:
        line = d.wait_for("maggied: plan ")
        if " swapped in at update " in line:
            return line


def kill_and_restart_planned(tmp_path, kills, swap_kills, child_kills):
    """model-based's lives ended by SIGKILL — at random moments, right after a plan swap — and
    its planning process killed under it; each restart resumes at the journal's update and
    puts in the journal's last plan, and nothing reported durable is lost."""
    from test_online_planning import planning_processes
    config = write_config(tmp_path, policy='"model-based"', time_scale="500", snapshot_every="7")
    # a plan at every chance (every 10 decisions, whatever moved): swaps to aim at, all along
    config.write_text(config.read_text() + "[personality.model_based]\nreplan_every = 10\n"
                      "replan_tolerance = 0.0\n"
                      "[maggied.retention]\nmax_mb = 1.0\n")    # segments of 20 KB: rotations too
    state_dir = tmp_path / "state"
    journal = state_dir / "journal.jsonl"
    rng = random.Random(20261217)
    last_durable, lives, swaps_hit, children_hit = -1, 0, 0, 0

    def start():
        nonlocal lives
        expected_plan = plan_in_journal(journal)
        d = Daemon(config, "--print-updates")
        first = d.wait_for("maggied ")
        at = resumed_at(first)
        assert at >= last_durable + 1, (at, last_durable)
        if expected_plan is not None:                       # the journal's last plan, put back
            assert f", plan {expected_plan} (swapped in" in first, (first, expected_plan)
        d.wait_for("maggied: ready")
        lives += 1
        return d, at

    def after_kill(d, at):
        nonlocal last_durable
        lines = d.drain()
        seen = durable_indices(lines)
        if seen:
            assert seen == list(range(seen[0], seen[-1] + 1)) and seen[0] == at
            last_durable = seen[-1]
        assert "Traceback" not in d.proc.stderr.read()

    moments = ["swap"] * swap_kills + ["child"] * child_kills + ["random"] * kills
    while moments:
        moment = moments.pop(0)
        d, at = start()
        if moment == "swap":
            wait_for_swap(d)
            swaps_hit += 1                                  # killed right after the swap
        elif moment == "child":
            for _ in range(rng.randint(1, 3)):
                d.wait_for("durable ")
            for child in planning_processes(d.proc.pid):
                os.kill(child, signal.SIGKILL)
            children_hit += 1
            for _ in range(3):                              # the service lives on
                d.wait_for("durable ")
            assert d.proc.poll() is None
        else:
            for _ in range(rng.randint(1, 4)):
                d.wait_for("durable ")
            time.sleep(rng.uniform(0.0, 0.05))
        d.kill()
        after_kill(d, at)
    d, _ = start()
    d.wait_for("durable ")
    assert d.terminate() == 0
    entries = journal_entries(journal)
    updates = [e for e in entries if e.get("kind") is None]
    total = durable_updates(journal)
    assert [e["index"] for e in updates] == list(range(total - len(updates), total))
    assert all("experience" in e for e in updates) and total > last_durable
    assert live_segment(journal) >= 1                       # the journal was cut, under the kills
    return lives, swaps_hit, children_hit, total


def test_model_based_sigkills_and_a_killed_planning_process_lose_nothing(tmp_path):
    kill_and_restart_planned(tmp_path, PLANNED_KILLS, SWAP_KILLS, CHILD_KILLS)


@pytest.mark.slow
@pytest.mark.timeout(7200)
def test_model_based_100_random_20_after_a_swap_10_at_the_planning_process(tmp_path):
    """``pytest -m slow``: the README's figure."""
    lives, swaps, children, updates = kill_and_restart_planned(tmp_path, *SLOW_PLANNED)
    print(f"\nmodel-based: {SLOW_PLANNED[0]} random SIGKILLs, {swaps} right after a plan swap, "
          f"{children} of the planning process; {lives} lives, {updates} updates: nothing durable "
          "lost, each restart on the journal's plan")


def test_a_clean_stop_keeps_the_robot_time_explored(lab, state):
    """The snapshot's explore_s written as 0 restarted exploration at every clean restart (and
    passed every test): what the snapshot keeps is every explore step's time."""
    import sqlite3

    from maggie_hw.decision.layout import ActionLayout
    from maggie_hw.decision.qtables import ObjectQTables, load_tables
    config, d = state
    header = load_tables(ObjectQTables(ActionLayout(lab), 1.0), d / "qtables.npz")
    with sqlite3.connect(d / "decisions.sqlite") as db:
        explored = db.execute("SELECT SUM(duration_s) FROM steps WHERE phase = 'explore'").fetchone()[0]
    assert explored > 0 and header["explore_s"] == pytest.approx(explored, rel=1e-9)


def test_every_journal_line_is_synced_before_it_counts(tmp_path, monkeypatch):
    """``os.fsync`` taken out of the journal's one write passed every test."""
    from maggie_hw.service.state import journal as journal_file
    synced = []
    monkeypatch.setattr(journal_file.os, "fsync", lambda fd: synced.append(os.fstat(fd).st_size))
    fd = os.open(tmp_path / "j", os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o640)
    try:
        journal_file.append_all(fd, b"one line\n")
        journal_file.append_all(fd, b"another\n")
    finally:
        os.close(fd)
    assert synced == [9, 17]                 # each write on disk, whole, before it returns
