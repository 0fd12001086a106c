"""Durable learning: SIGKILL at random moments loses no completed update, and restarts resume
exactly; bad state files are clear errors that overwrite nothing."""

import json
import random
import time
import zlib

import numpy as np
import pytest

from maggie_hw.decision.layout import ActionLayout
from maggie_hw.decision.learning import oql_update
from maggie_hw.decision.qtables import ObjectQTables, load_tables

from service_helpers import Daemon, durable_indices, run_to_end, write_config

KILLS = 22


def journal_entries(path):
    lines = path.read_bytes().split(b"\n")
    assert lines[-1] == b""                                  # every line complete
    out = []
    for raw in lines[1:-1]:
        crc, body = raw.decode().split(" ", 1)
        assert int(crc, 16) == zlib.crc32(body.encode())
        out.append(json.loads(body))
    return out


def test_sigkill_at_random_moments_loses_no_completed_update(lab, tmp_path):
    config = write_config(tmp_path)
    journal = tmp_path / "state" / "journal.jsonl"
    rng = random.Random(20261213)
    last_durable = -1
    resumed = []
    waited = 0
    for life in range(KILLS):
        d = Daemon(config, "--print-updates")
        first = d.wait_for("maggied ")
        at = int(first.split("resumed at update ")[1].split()[0])
        # nothing that was reported durable before the kill is missing after it
        assert at >= last_durable + 1, (life, at, last_durable)
        if journal.exists():
            assert at == len(journal_entries(journal))
        resumed.append(at)
        d.wait_for("maggied: ready")
        # a random moment: after a random number of durable updates, then a random delay
        # (so the kill lands anywhere in a step: skill, update, journal write, snapshot)
        k = rng.randint(1, 4)
        waited += k
        for _ in range(k):
            d.wait_for("durable ")
        time.sleep(rng.uniform(0.0, 0.05))
        d.kill()
        seen = durable_indices(d.drain())
        if seen:
            assert seen == list(range(seen[0], seen[-1] + 1)) and seen[0] == at
            last_durable = seen[-1]
    # the last life ends cleanly, and the service went on learning across all of them
    d = Daemon(config, "--print-updates")
    first = d.wait_for("maggied ")
    assert int(first.split("resumed at update ")[1].split()[0]) >= last_durable + 1
    d.wait_for("maggied: ready")
    d.wait_for("durable ")
    assert d.terminate() == 0
    entries = journal_entries(journal)
    assert [e["index"] for e in entries] == list(range(len(entries)))
    assert len(entries) >= waited + 1 and resumed == sorted(resumed) and resumed[-1] > resumed[1]
    # replay every completed update from the initial tables: the same numbers, bit for bit
    replay = ObjectQTables(ActionLayout(lab), lab.personality.initial_q)
    for e in entries:
        before, after = oql_update(replay, e["action"], e["inner"], tuple(e["states"]), e["reward"],
                                   e["inner_next"], tuple(e["states_next"]), e["alpha"],
                                   lab.personality.gamma)
        assert (before, after) == (e["q_before"], e["q_after"])
    saved = ObjectQTables(ActionLayout(lab), 1.0)
    header = load_tables(saved, tmp_path / "state" / "qtables.npz")
    assert header["updates"] == len(entries)
    assert all(np.array_equal(a, b) for a, b in zip(replay.tables, saved.tables))
    # the schedule resumed too: alpha follows the update count across every restart
    from maggie_hw.decision.schedule import explore_alpha
    for e in entries:
        if e["phase"] == "explore":
            assert e["alpha"] == explore_alpha(e["index"], lab.personality.explore)


@pytest.fixture
def state(tmp_path):
    """A state directory after a short, clean run."""
    config = write_config(tmp_path)
    done = run_to_end(config, "--hours", "0.3")
    assert done.returncode == 0, done.stderr
    return config, tmp_path / "state"


def files(directory):
    return {p.name: p.read_bytes() for p in sorted(directory.iterdir()) if p.is_file()}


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
    assert done.returncode == 2 and "written for scenario 'lab'" in done.stderr or \
        "journal of scenario 'lab'" in done.stderr
    assert files(d) == before


def test_not_a_journal(state):
    config, d = state
    (d / "qtables.npz").unlink()
    (d / "journal.jsonl").write_bytes(b"hello, this is not a journal\n")
    refuse(config, d, "journal.jsonl:1", "corrupt journal line")


def test_fresh_flag_keeps_the_old_state_aside(state):
    config, d = state
    (d / "journal.jsonl").write_bytes(b"garbage\n")
    done = run_to_end(config, "--hours", "0.1", "--fresh")
    assert done.returncode == 0, done.stderr
    assert "resumed at update 0" in done.stdout
    kept = [p for p in d.iterdir() if p.name.startswith("journal.jsonl.old-")]
    assert len(kept) == 1 and kept[0].read_bytes() == b"garbage\n"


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
