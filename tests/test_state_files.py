"""What the service reads from its disk and an operator's: each file read once, bounded, of the
kind expected; a snapshot bound to its journal; a plan that cannot be read made again from the
journal; what a kill left behind cleaned up."""

import hashlib
import io
import json
import os
import sys

import numpy as np
import pytest

from maggie_hw.decision.agent import Agent
from maggie_hw.decision.model_based import ModelBasedPolicy, empty_plan
from maggie_hw.decision.qtables import MAX_TABLES_BYTES, save_tables
from maggie_hw.errors import StateFileError
from maggie_hw.planning.background import BackgroundPlanner
from maggie_hw.service.state.learning_store import LearningStore

from service_helpers import journal_entries, write_config


def oql_store(scenario, state_dir):
    state_dir.mkdir(exist_ok=True)
    store = LearningStore(state_dir, Agent(scenario, "oql", np.random.default_rng(0)))
    store.open()
    return store


def planned_store(scenario, state_dir):
    state_dir.mkdir(exist_ok=True)
    planner = BackgroundPlanner(scenario, np.random.SeedSequence(0))     # never asked: no process
    policy = ModelBasedPolicy(scenario, planner, np.random.default_rng(0),
                              plan=empty_plan(len(planner.planned_actions)))
    store = LearningStore(state_dir, Agent(scenario, policy, np.random.default_rng(0)))
    store.open()
    return store, policy


def tables_file(lab, path, value):
    store_agent = Agent(lab, "oql", np.random.default_rng(0))
    store_agent.policy.tables.fill(value)
    save_tables(store_agent.policy.tables, path)
    return path


@pytest.mark.parametrize("kind", ["/dev/zero", "fifo", "directory", "huge"])
def test_a_device_a_fifo_a_directory_or_a_huge_file_is_refused_at_once(lab, tmp_path, kind):
    """``console load /dev/zero`` was read without a bound (MemoryError, the service gone); a
    FIFO blocked the decision loop for good. Neither is a tables file: one line, at once."""
    store = oql_store(lab, tmp_path / "state")
    try:
        if kind == "fifo":
            source = tmp_path / "x.npz"
            os.mkfifo(source)                      # nobody ever writes: a read would block
            said = "is a FIFO"
        elif kind == "directory":
            source, said = tmp_path, "is a directory"
        elif kind == "huge":
            source = tmp_path / "huge.npz"
            with open(source, "wb") as f:
                f.truncate(MAX_TABLES_BYTES + 1)    # sparse: nothing is written
            said = f"{MAX_TABLES_BYTES + 1} bytes, more than"
        else:
            source, said = "/dev/zero", "is a character device"
        with pytest.raises(StateFileError, match=said) as info:
            store.check_load(type(tmp_path)(source))
        assert str(source) in str(info.value) and "\n" not in str(info.value)
    finally:
        store.close()


def test_a_load_reads_its_file_once_and_keeps_the_bytes_it_applied(lab, tmp_path):
    """The loader read the bytes, then opened the path again to check them: a file swapped by
    rename in between was journaled as one and applied as the other."""
    source = tables_file(lab, tmp_path / "a.npz", 3.0)
    opened = []
    watching = [True]

    def hook(event, args):
        if watching[0] and event == "open" and isinstance(args[0], (str, bytes, os.PathLike)) \
                and os.fsdecode(args[0]) == str(source):
            opened.append(event)

    sys.addaudithook(hook)                          # (hooks stay: this one is switched off below)
    store = oql_store(lab, tmp_path / "state")
    try:
        data, scratch = store.check_load(source)
        watching[0] = False
        assert len(opened) == 1
        tables_file(lab, source, 9.0)              # the file changes after it was read
        name = store.load(data, scratch, str(source))
        kept = (tmp_path / "state" / name).read_bytes()
        assert kept == data and kept != source.read_bytes()
        assert float(store.agent.policy.tables.tables[0].flat[0]) == 3.0
        line = journal_entries(tmp_path / "state" / "journal.jsonl")[-1]
        assert line["sha256"] == hashlib.sha256(data).hexdigest()
    finally:
        watching[0] = False
        store.close()


@pytest.mark.parametrize("what", ["npy", "npz"])
def test_a_file_of_pickled_objects_is_named_for_what_it_is(lab, tmp_path, what):
    """numpy's own message ("... you can load it unsafely using allow_pickle=...") invited an
    operator to do what must never be done; say what the file holds and what was expected."""
    path = tmp_path / f"objects.{what}"
    objects = np.array([{"a": 1}], dtype=object)
    buf = io.BytesIO()
    if what == "npy":
        np.save(buf, objects, allow_pickle=True)
    else:
        np.savez(buf, header=np.frombuffer(b"{}", dtype=np.uint8), tables=objects)
    path.write_bytes(buf.getvalue())
    store = oql_store(lab, tmp_path / "state")
    try:
        with pytest.raises(StateFileError) as info:
            store.check_load(path)
    finally:
        store.close()
    message = str(info.value)
    assert "allow_pickle" not in message and "unsafely" not in message
    assert "maggie-hw tables file" in message
    if what == "npz":
        assert "pickled Python objects" in message


def test_the_last_load_and_the_plan_in_use_survive_a_restart(lab, tmp_path):
    """The status named the plan swapped in before a load, not the loaded one; after a
    restart it said no tables had been loaded."""
    state = tmp_path / "state"
    store, policy = planned_store(lab, state)
    try:
        first = ModelBasedPolicy(lab, policy.planner, np.random.default_rng(0),
                                 plan=empty_plan(len(policy.planner.planned_actions)))
        first.plan.q = np.array([[1.0] * len(policy.planner.planned_actions)])
        first.plan.index = {42: 0}
        store.swap_plan(first.plan, 0, 0.1, [])
        assert store.last_plan["kind"] == "plan" and store.last_load is None
        from maggie_hw.decision.model_based import save_plan
        loaded_plan = empty_plan(len(policy.planner.planned_actions))
        loaded_plan.q = np.array([[2.0] * len(policy.planner.planned_actions)])
        loaded_plan.index = {7: 0}
        save_plan(loaded_plan, lab, policy.planner.planned_actions, tmp_path / "mine.npz")
        data, checked = store.check_load(tmp_path / "mine.npz")
        store.load(data, checked, str(tmp_path / "mine.npz"))
        assert store.last_plan["kind"] == "load" and store.last_plan["source"] == str(tmp_path / "mine.npz")
        assert policy.plan.index == {7: 0}
    finally:
        store.close()
    again, policy = planned_store(lab, state)
    try:
        assert again.last_load == again.last_plan and again.last_load["source"] == str(tmp_path / "mine.npz")
        assert policy.plan.index == {7: 0}
    finally:
        again.close()


def npz_arrays(path):
    with np.load(path) as npz:
        return {k: npz[k] for k in npz.files}


def write_npz(path, arrays):
    with open(path, "wb") as f:
        np.savez(f, **arrays)


def test_another_runs_tables_under_this_runs_header_are_refused(state, tmp_path, maggied):
    """The header (update count, journal digest) is this run's, the tables another's: it
    started with rc 0 and failed later, in a replay. The tables are bound to the journal."""
    config, state = state
    other_dir = tmp_path / "other"
    other_dir.mkdir()
    assert maggied("--config", write_config(other_dir, seed="6"), "--hours", "0.3").returncode == 0
    mine, theirs = npz_arrays(state / "qtables.npz"), npz_arrays(other_dir / "state" / "qtables.npz")
    spliced = {**theirs, "header": mine["header"]}
    assert any(not np.array_equal(mine[k], theirs[k]) for k in mine if k != "header")
    write_npz(state / "qtables.npz", spliced)
    before = (state / "journal.jsonl").read_bytes()
    done = maggied("--config", config, "--hours", "0.4")
    assert done.returncode == 2, done.stderr
    assert "another run's tables under this run's header" in done.stderr and "--fresh" in done.stderr
    assert (state / "journal.jsonl").read_bytes() == before


def test_a_snapshot_without_a_tables_digest_is_rebuilt_from_the_journal(state, maggied, lab):
    """One written before snapshots carried the digest of their tables: the journal alone is
    trusted, and replayed from the start."""
    config, state = state
    arrays = npz_arrays(state / "qtables.npz")
    header = json.loads(arrays["header"].tobytes())
    del header["tables_sha256"]
    arrays["header"] = np.frombuffer(json.dumps(header).encode(), dtype=np.uint8)
    write_npz(state / "qtables.npz", arrays)
    updates = sum(1 for e in journal_entries(state / "journal.jsonl") if e.get("kind") is None)
    done = maggied("--config", config, "--hours", "0.4")
    assert done.returncode == 0, done.stderr
    assert "no journal or tables digest" in done.stderr
    assert f"resumed at update {updates} ({updates} replayed" in done.stdout


def test_temp_files_a_kill_left_are_removed(state, maggied):
    """Temp files of plans and loads survived every restart; a plan file whose journal line
    never came is not left either. Files the journal names are kept."""
    config, state = state
    left = [state / ".plan-000001.npz.k1ll3d.tmp", state / ".loaded-0001.npz.abc.tmp",
            state / ".qtables.npz.x.tmp", state / "plan-000001.npz"]
    for path in left:
        path.write_bytes(b"half a file")
    keep = state / "notes.tmp"
    keep.write_bytes(b"not ours")
    done = maggied("--config", config, "--hours", "0.4")
    assert done.returncode == 0, done.stderr
    assert not any(p.exists() for p in left) and keep.exists()
    assert all(str(p) in done.stderr for p in left)


def test_a_plan_file_that_cannot_be_read_is_made_again_from_the_journal(tmp_path, maggied):
    """model-based's plan files hold what the journal's experience records can give again:
    a corrupt one was refused with advice to start afresh; now the plan is rebuilt."""
    config = write_config(tmp_path, policy='"model-based"', time_scale="2000", snapshot_every="0")
    state = tmp_path / "state"
    done = maggied("--config", config, "--hours", "0.5")
    assert done.returncode == 0, done.stderr
    (state / "qtables.npz").unlink(missing_ok=True)            # the journal alone, then
    plans = [e for e in journal_entries(state / "journal.jsonl") if e.get("kind") == "plan"]
    assert plans
    last = state / plans[-1]["file"]
    last.write_bytes(last.read_bytes()[:100])                 # torn by a disk fault
    lived = sum(1 for e in journal_entries(state / "journal.jsonl") if e.get("kind") is None)
    done = maggied("--config", config, "--hours", "0.7")
    assert done.returncode == 0, done.stderr
    assert str(last) in done.stderr and "the plan is rebuilt from the journal's experience" in done.stderr
    assert f"making the first plan, from the scenario's numbers and {lived} skills lived" in done.stdout
    after = [e for e in journal_entries(state / "journal.jsonl") if e.get("kind") == "plan"]
    assert len(after) > len(plans) and after[len(plans)]["made_from"] == lived


def test_console_load_passes_the_file_it_opened(lab, tmp_path):
    """The service opened the path itself, and its unit's ProtectHome and PrivateTmp hide ~
    and /tmp from it: an operator's load failed. The console opens the file and passes it on
    the socket; the service reads that. A descriptor named in the JSON is no descriptor."""
    from test_service_abuse import InProcessService

    from maggie_hw.service.doors.control_client import request
    source = tables_file(lab, tmp_path / "mine.npz", 4.0)
    svc = InProcessService(tmp_path)
    try:
        fd = os.open(source, os.O_RDONLY)
        try:
            source.unlink()                          # gone by name: only the open file is left
            reply = request(svc.socket, {"cmd": "load", "path": str(source)}, timeout=10, fd=fd)
        finally:
            os.close(fd)
        assert reply["ok"] is True, reply
        assert reply["kept_as"] == "loaded-0001.npz"
        reply = request(svc.socket, {"cmd": "load", "path": str(source), "fd": 0}, timeout=10)
        assert reply["ok"] is False and "no such file" in reply["error"]
    finally:
        assert svc.stop() == 0


def test_files_the_tools_write_have_the_mode_of_any_new_file(lab, tmp_path):
    """``maggie train -o`` wrote 0600 files the service's user could not read."""
    from maggie_hw.cli import main
    old = os.umask(0o022)
    try:
        assert main(["train", "--hours", "0.2", "--quiet", "-o", str(tmp_path / "t.npz")]) == 0
    finally:
        os.umask(old)
    assert (tmp_path / "t.npz").stat().st_mode & 0o777 == 0o644


def test_the_state_files_are_0640_whatever_the_umask(tmp_path):
    """The journal was 0640 and the decision log, its WAL and the snapshot whatever the umask
    gave (0644 outside the unit): every file of the state is the service's, its group reads."""
    import subprocess

    from service_helpers import write_config
    config = write_config(tmp_path, snapshot_every="3")
    done = subprocess.run([sys.executable, "-m", "maggie_hw.service.maggied", "--config", str(config),
                           "--hours", "0.2"], capture_output=True, text=True, timeout=300,
                          preexec_fn=lambda: os.umask(0o022))
    assert done.returncode == 0, done.stderr
    state = tmp_path / "state"
    files = [p for p in state.iterdir() if p.is_file()]
    assert {"journal.jsonl", "decisions.sqlite", "qtables.npz", "robot_time.json"} <= {p.name for p in files}
    modes = {p.name: p.stat().st_mode & 0o777 for p in files}
    assert all(m == 0o640 for m in modes.values()), modes


def test_the_plots_rebuild_the_tables_the_service_held_loads_included(lab, tmp_path, capsys):
    """``maggie plot`` rebuilt Fig 4/5 from the updates only: after a ``console load``, entries
    differed from the live tables and the load was not marked. With the journal beside the
    log, the loads are applied where they happened; a log of another scenario is refused."""
    from test_service_abuse import InProcessService, status

    from maggie_hw.cli import main
    from maggie_hw.decision.layout import ActionLayout
    from maggie_hw.decision.qtables import ObjectQTables, load_tables
    from maggie_hw.service.doors.control_client import request
    from maggie_hw.service.readers.log_set import LogSet
    from maggie_hw.service.readers.plots import tables_from_log

    from service_helpers import wait_until
    source = tables_file(lab, tmp_path / "mine.npz", 4.0)
    svc = InProcessService(tmp_path)
    try:
        assert wait_until(lambda: status(svc.socket)["updates"] >= 5)
        assert request(svc.socket, {"cmd": "load", "path": str(source)}, timeout=10)["ok"]
        at = status(svc.socket)["updates"]
        assert wait_until(lambda: status(svc.socket)["updates"] >= at + 5)
    finally:
        assert svc.stop() == 0
    state = tmp_path / "state"
    live = ObjectQTables(ActionLayout(lab), 1.0)
    load_tables(live, state / "qtables.npz")
    with LogSet([state]) as log:
        rows = list(log.rows())
        loads = [e for e in log.marks() if e["kind"] == "load"]
    rebuilt = tables_from_log(rows, lab, loads, state)
    updates_only = tables_from_log(rows, lab)
    assert len(loads) == 1
    assert all(np.array_equal(a, b) for a, b in zip(rebuilt.tables, live.tables))
    assert not all(np.array_equal(a, b) for a, b in zip(updates_only.tables, live.tables))
    assert main(["plot", str(state / "decisions.sqlite"), "-o", str(tmp_path / "plots")]) == 0
    assert main(["plot", str(state / "decisions.sqlite"), "--scenario", "lab_elsewhere",
                 "-o", str(tmp_path / "plots")]) == 2
    assert "a log of scenario 'lab', not of 'lab_elsewhere'" in capsys.readouterr().err
