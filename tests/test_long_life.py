"""A robot that lives for a year: the journal in segments, a start that reads only the last
one, a state kept within its retention, and every log of the service's own read back — by
report, plot, export and calibrate — as a rotated set."""

from __future__ import annotations

import json
import sqlite3
from pathlib import Path

import numpy as np
import pytest

from maggie_hw.cli import main
from maggie_hw.decision.agent import Agent
from maggie_hw.decision.model_based import PLAN_KIND, ModelBasedPolicy
from maggie_hw.decision.qtables import read_tables_file
from maggie_hw.loop.step import take_step
from maggie_hw.planning.planner import SimPlanner
from maggie_hw.scenario import load_scenario
from maggie_hw.service.readers.log_set import LogSet
from maggie_hw.service.state import segments
from maggie_hw.service.state.decision_log import DecisionLog
from maggie_hw.service.state.learning_store import LearningStore
from maggie_hw.service.state.retention import rotated_logs
from maggie_hw.sim.env import SimEnv

from service_helpers import Daemon, check_replay, journal_entries, run_to_end, wait_until, write_config


def agent_for(world, policy: str, seed: int = 0) -> Agent:
    if policy != "model-based":
        return Agent(world, policy, np.random.default_rng(seed))
    planner = SimPlanner(world, np.random.SeedSequence([seed, 7]))
    return Agent(world, ModelBasedPolicy(world, planner, np.random.default_rng(seed)),
                 np.random.default_rng(seed))


def live(world, policy: str, state: Path, steps: int, segment_bytes: int, snapshot_every: int = 10,
         lives: int = 1, stop_snapshot: bool = True) -> Agent:
    """``steps`` skills of ``policy`` in the simulated ``world``, each update made durable by a
    LearningStore in ``state`` (journal cut at ``segment_bytes``), over ``lives`` openings of
    the store (each one resumes the last); the agent as it is at the end."""
    state.mkdir(parents=True, exist_ok=True)
    env = SimEnv(world)
    obs, _ = env.reset(3)
    agent = None
    for life in range(lives):
        agent = agent_for(world, policy, life)
        store = LearningStore(state, agent, snapshot_every, segment_bytes)
        store.open()
        try:
            for _ in range(steps // lives):
                step = take_step(env, agent, obs)
                if step.update is not None:
                    store.append(step.update, agent.phase, env.time_s, env.time_s)
                obs = step.after
            if stop_snapshot:
                store.snapshot()
        finally:
            store.close()
    assert agent is not None
    return agent


def reopened(world, policy: str, state: Path) -> tuple[Agent, LearningStore]:
    agent = agent_for(world, policy, 99)
    store = LearningStore(state, agent)
    store.open()
    store.close()
    return agent, store


def learned(agent: Agent) -> object:
    """What an agent has learned, comparable exactly: its tables, or its plan and memory."""
    policy = agent.policy
    if isinstance(policy, ModelBasedPolicy):
        return (policy.plan.q.tolist(), sorted(policy.plan.index.items()), policy.records,
                policy.tries.tolist(), json.dumps(policy.memory()["planner"], sort_keys=True))
    return [t.tolist() for t in policy.tables.arrays().values()]


@pytest.mark.parametrize("policy", ["oql", "model-based"])
def test_a_restart_after_rotation_resumes_exactly_what_one_without_resumes(policy, tmp_path):
    """The same skills made durable twice: by a store whose journal is cut every few KB (over
    three lives), and by one never cut. Reopened, both give back the same tables — or the same
    plan, counts and estimator state — as the agent that lived it; the cut one read only its
    live segment and its snapshot, whose update count and progress its header carries."""
    world = load_scenario("lab_real" if policy == "model-based" else "lab")
    steps, cut_at = (150, 40_000) if policy == "model-based" else (300, 6_000)
    lived = live(world, policy, tmp_path / "cut", steps, cut_at, lives=3)
    whole = live(world, policy, tmp_path / "whole", steps, 0, lives=3)
    assert learned(lived) == learned(whole)
    kept = segments.journal_set(tmp_path / "cut")
    assert len(kept) >= 4 and len(segments.journal_set(tmp_path / "whole")) == 1
    for d in ("cut", "whole"):
        again, store = reopened(world, policy, tmp_path / d)
        assert learned(again) == learned(lived), d
        assert store.progress.updates == lived.updates
    _, store = reopened(world, policy, tmp_path / "cut")
    assert store.segment == len(kept) - 1 and store.replayed == 0       # nothing but the live segment
    # the chain: each segment's header names the previous segment's bytes and its own base
    for before, after in zip(kept, kept[1:]):
        import hashlib
        header = journal_entries_with_header(after)[0]
        assert header["follows_sha256"] == hashlib.sha256(before.read_bytes()).hexdigest()
        base = tmp_path / "cut" / header["base"]["file"]
        assert header["base"]["sha256"] == hashlib.sha256(base.read_bytes()).hexdigest()


def journal_entries_with_header(path: Path) -> list[dict]:
    return [json.loads(line.split(" ", 1)[1]) for line in path.read_text().splitlines()]


def test_a_kill_inside_a_rotation_is_found_and_cleaned_at_the_next_start(lab, tmp_path):
    """The three steps of a rotation, each one the last before a kill: a base no header names,
    then the live segment under its archive name too. The next start removes each, says so,
    and resumes exactly; a rotation then goes through."""
    state = tmp_path / "state"
    agent = live(lab, "oql", state, 120, 0)
    tables = learned(agent)
    store = LearningStore(state, agent_for(lab, "oql"), 10, 0)
    store.open()
    store.kept.save_snapshot(state / segments.BASE.format(1), {"segment": 1})     # step 1 only
    segments.link_archive(state, 0)                                                 # step 2
    store.close()
    again, store = reopened(lab, "oql", state)
    assert learned(again) == tables
    assert not (state / segments.BASE.format(1)).exists()
    assert not (state / segments.SEGMENT.format(0)).exists()
    assert segments.journal_set(state) == [state / "journal.jsonl"]
    # and a rotation after it goes through
    live(lab, "oql", state, 60, 2_000)
    assert len(segments.journal_set(state)) > 1


def test_the_service_keeps_its_state_within_max_mb_and_reads_back_its_own_rotated_logs(lab, tmp_path, capsys):
    """maggied time-scaled with max_mb = 0.4: its journal cut into segments and its decision
    log rotated, the oldest of both removed. After each removal the state is within the bound,
    by the service's own count when it removed them (what it cannot do without is far less; a
    size read later by this test would race the service's next writes); restarted, it resumes
    at the journal's update and numbers its steps on; report, plot, export and calibrate read
    the state directory — the rotated logs and the live one — as one log whose steps are
    numbered 1, 2, 3 ... over the pieces kept, and report counts exactly the rows the pieces
    hold."""
    config = write_config(tmp_path, time_scale="3000", snapshot_every="5")
    config.write_text(config.read_text() + "\n[maggied.retention]\nmax_mb = 0.4\n")
    state = tmp_path / "state"
    sizes = []
    for _ in range(2):
        # each life until it has cut its journal twice and removed what retention removes (a
        # number of robot-hours would depend on how many steps a loaded machine fits in them)
        d = Daemon(config)
        first = d.wait_for("maggied ")
        d.wait_for("maggied: ready")
        cuts = removals = 0
        while cuts < 2 or removals < 1:
            line = d.wait_for("maggied: ")
            cuts += line.startswith("maggied: the journal's segment ")
            if line.startswith("maggied: retention"):
                removals += 1                   # the state's size as the service counted it
                sizes.append(float(line.rsplit("the state holds ", 1)[1].split()[0]) * 1e6)
        assert d.terminate() == 0
        d.drain()
        assert "Traceback" not in d.proc.stderr.read()
    assert "resumed at update" in first and "a new state" not in first
    assert sizes and max(sizes) <= 0.4e6, sizes
    live_header = journal_entries_with_header(state / "journal.jsonl")[0]
    assert len(rotated_logs(state)) >= 2 and live_header["segment"] >= 2
    assert any(line.startswith("maggied: decisions.sqlite rotated to decisions-") for line in d.seen)
    assert any(line.startswith("maggied: the journal's segment ") for line in d.seen)
    with LogSet([state]) as log:
        rows = list(log.rows())
        first_id = rows[0]["id"]
    assert [r["id"] for r in rows] == list(range(first_id, first_id + len(rows)))
    assert first_id > 1                                       # the oldest were removed
    times = [r["time_s"] for r in rows]
    assert times == sorted(times)
    capsys.readouterr()
    assert main(["report", str(state), "--json"]) == 0
    said = json.loads(capsys.readouterr().out)
    assert sum(p["decisions"] for p in said["results"][0]["phases"].values()) == len(rows)
    assert main(["export", str(state), "-o", str(tmp_path / "all.mcap"), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["channels"]["/maggie/step"] == len(rows)
    assert main(["plot", str(state / "decisions.sqlite"), "-o", str(tmp_path / "plots")]) == 0
    assert (tmp_path / "plots" / "wellbeing.png").exists()
    capsys.readouterr()
    assert main(["calibrate", str(state), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["steps"] > 0
    check_replay(lab, state)


def test_logs_of_two_robots_are_not_read_as_one(tmp_path, capsys):
    a, b = tmp_path / "a.sqlite", tmp_path / "b.sqlite"
    DecisionLog(a, "lab", policy="oql").close()
    DecisionLog(b, "lab_field", policy="oql").close()
    assert main(["report", str(a), str(b)]) == 2
    err = capsys.readouterr().err
    assert "not one robot's logs" in err and len(err.strip().splitlines()) == 1


def test_a_decision_log_a_reader_opens_is_never_written(tmp_path):
    """Readers opened the log read-write (and upgraded an older one in place, while the
    service might be writing it): a log read by report is byte for byte what it was."""
    log = tmp_path / "decisions.sqlite"
    DecisionLog(log, "lab", policy="oql").close()
    before = log.read_bytes()
    with LogSet([log]) as read:
        assert list(read.rows()) == []
    assert log.read_bytes() == before
    with pytest.raises(sqlite3.OperationalError), LogSet([log]) as read:
        read.logs[0].db.execute("INSERT INTO meta VALUES ('x', 'y')")


def test_fresh_sets_aside_the_segments_and_rotated_logs_too(tmp_path):
    config = write_config(tmp_path, time_scale="3000", snapshot_every="5")
    config.write_text(config.read_text() + "\n[maggied.retention]\nmax_mb = 0.5\n")
    state = tmp_path / "state"
    d = Daemon(config)                          # until its journal and its log were each cut
    try:
        assert wait_until(lambda: len(segments.journal_set(state)) >= 2 and rotated_logs(state),
                          timeout=240)
    finally:
        assert d.terminate() == 0
    assert len(segments.journal_set(state)) >= 2 and rotated_logs(state)
    before = sorted(p.name for p in state.iterdir() if p.name.startswith(("journal", "base-", "decisions")))
    done = run_to_end(config, "--hours", "0.1", "--fresh")
    assert done.returncode == 0, done.stderr
    assert "a new state" in done.stdout
    aside = {p.name.split(".old-")[0] + p.name.split(".old-")[1][15:] for p in state.iterdir()
             if ".old-" in p.name}                       # the name, less its .old-<stamp>
    assert set(before) <= aside, set(before) - aside
    with LogSet([state], say=False) as log:
        assert next(log.rows())["id"] == 1                 # the new run's own steps only


def test_the_services_log_exports_and_reports_while_the_service_writes_it(tmp_path, capsys):
    """``maggie export /var/lib/maggie/decisions.sqlite``, the example the docs give, failed on
    maggied's own log; and a reader opened the log read-write under the running service. Read
    while the service writes it — its WAL in use — export and report work and agree, and the
    service goes on writing."""
    config = write_config(tmp_path, time_scale="500")
    state = tmp_path / "state"
    d = Daemon(config, "--print-updates")
    try:
        d.wait_for("maggied: ready")
        for _ in range(4):
            d.wait_for("durable ")
        capsys.readouterr()
        assert main(["export", str(state / "decisions.sqlite"), "-o", str(tmp_path / "live.mcap"),
                     "--json"]) == 0
        exported = json.loads(capsys.readouterr().out)["channels"]["/maggie/step"]
        assert main(["report", str(state / "decisions.sqlite"), "--json"]) == 0
        reported = json.loads(capsys.readouterr().out)["results"][0]["phases"]
        assert exported >= 4 and exported <= sum(p["decisions"] for p in reported.values())
        n = int(d.wait_for("durable ").split()[1])
        assert n >= 4
    finally:
        assert d.terminate() == 0
    assert "Traceback" not in d.proc.stderr.read()


@pytest.mark.parametrize("policy", ["oql", "model-based"])
def test_a_start_parses_only_the_lines_after_the_snapshot(policy, tmp_path, monkeypatch):
    """A start parsed every line of the live segment (0.7 s for 5 MB of model-based's
    experience records, on a loaded machine) although the snapshot already held what they
    taught. It checks every line's checksum and parses only the header and the lines after
    the snapshot — here, after a few more updates than the last snapshot covers."""
    from maggie_hw.service.state import journal as journal_file
    world = load_scenario("lab_real" if policy == "model-based" else "lab")
    state = tmp_path / "state"
    lived = live(world, policy, state, 60, 0, snapshot_every=25, stop_snapshot=False)
    parsed = []
    real = journal_file.parse_line
    monkeypatch.setattr(journal_file, "parse_line",
                        lambda raw, path, n: parsed.append(n) or real(raw, path, n))
    again, store = reopened(world, policy, state)
    assert learned(again) == learned(lived)
    lines = len(journal_entries(state / "journal.jsonl"))
    covered = read_tables_file(state / "qtables.npz", PLAN_KIND if policy == "model-based" else "object",
                               world, numbers_may_differ=True)[0]["journal_lines"]
    assert parsed == [1, *range(2 + covered, 2 + lines)] and 0 < lines - covered < lines // 2, (parsed, lines)


def test_an_archived_segment_goes_with_its_base_and_the_tables_it_loaded_only(tmp_path):
    """What retention removes together, read from the segments' headers alone (no segment is
    parsed whole: that was most of a restart at 500 h): an archive, its base, and the tables
    loaded while it was live — never those the live segment loaded."""
    from maggie_hw.service.state.journal import journal_line
    from maggie_hw.service.state.retention import units

    def segment(name, number, loads, robot_s):
        head = {"kind": "header"} if number == 0 else {
            "kind": "header", "segment": number, "loads": loads, "progress": {"robot_s": robot_s}}
        (tmp_path / name).write_bytes(journal_line(head))

    segment("journal-000000.jsonl", 0, 0, 0.0)
    segment("journal-000001.jsonl", 1, 2, 100.0)
    segment("journal.jsonl", 2, 3, 200.0)
    for n in (1, 2):
        (tmp_path / f"base-00000{n}.npz").write_bytes(b"x")
    for k in range(1, 5):
        (tmp_path / f"loaded-{k:04d}.npz").write_bytes(b"x")
    got = [(u.end_s, sorted(p.name for p in u.paths)) for u in units(tmp_path)]
    assert got == [(100.0, ["journal-000000.jsonl", "loaded-0001.npz", "loaded-0002.npz"]),
                   (200.0, ["base-000001.npz", "journal-000001.jsonl", "loaded-0003.npz"])]


def test_keep_days_removes_what_ended_too_long_ago_even_within_max_mb(tmp_path, capsys):
    """``keep_days``: a rotated decision log whose last step ended more than that many
    robot-days ago goes, though the state is far under ``max_mb``; a younger one stays, and so
    does the live log."""
    from maggie_hw.service.config import Retention
    from maggie_hw.service.state.retention import Pruner

    day = 86400.0
    for name, end in (("decisions-000001.sqlite", 1 * day), ("decisions-000002.sqlite", 9 * day)):
        log = DecisionLog(tmp_path / name, "lab", policy="oql")
        log.db.execute("INSERT INTO steps (id, time_s, duration_s, phase, drives, drives_after, motivations, "
                       "dominant, states, states_after, action, status, reason, reward, wellbeing, "
                       "wellbeing_after, wb_integral, secure_s, depleted) VALUES (1, ?, 10, 'explore', '{}', "
                       "'{}', '{}', 'none', '{}', '{}', 'remain', 'succeeded', '', 0, 20, 20, 200, 10, 0)",
                       (end - 10,))
        log.db.commit()
        log.close()
    DecisionLog(tmp_path / "decisions.sqlite", "lab", policy="oql").close()
    removed = Pruner(tmp_path, Retention(max_mb=500, keep_days=5)).prune(now_s=10 * day)
    assert {p.name for p in removed} - {"decisions-000001.sqlite-wal", "decisions-000001.sqlite-shm"} \
        == {"decisions-000001.sqlite"}
    assert (tmp_path / "decisions-000002.sqlite").exists() and (tmp_path / "decisions.sqlite").exists()
    assert Pruner(tmp_path, Retention(max_mb=500, keep_days=0)).prune(now_s=100 * day) == []


def test_a_base_a_kill_left_between_a_segment_and_its_removal_is_removed_at_the_next_start(
        tmp_path, capsys):
    """Retention removes an archived segment, then its base: a kill between left the base for
    ever (290 KB through 31 later lives). A start removes it, and says so; the bases of the
    segments kept, and the live one's, stay."""
    for name in ("journal.jsonl", "journal-000002.jsonl", "base-000001.npz", "base-000002.npz",
                 "base-000003.npz", "base-000004.npz"):
        (tmp_path / name).write_bytes(name.encode())
    segments.clean_rotation(tmp_path, 3)                  # the live segment is 3
    left = sorted(p.name for p in tmp_path.iterdir())
    assert left == ["base-000002.npz", "base-000003.npz", "journal-000002.jsonl", "journal.jsonl"]
    err = capsys.readouterr().err
    assert "base-000001.npz: removed, the base of a segment retention had removed" in err
    assert "base-000004.npz: removed, a rotation of the journal a crash interrupted" in err


def test_every_file_retention_cannot_remove_is_said_once_a_day_each(tmp_path, monkeypatch, capsys):
    """Of two files made unremovable only the first was ever warned about."""
    from maggie_hw.service.state import retention

    for n in (1, 2):
        DecisionLog(tmp_path / f"decisions-{n:06d}.sqlite", "lab", policy="oql").close()
    stuck = {tmp_path / "decisions-000001.sqlite", tmp_path / "decisions-000002.sqlite"}
    real = Path.unlink

    def unlink(self, *args, **kwargs):
        if self in stuck:
            raise PermissionError(1, "Operation not permitted")
        return real(self, *args, **kwargs)
    monkeypatch.setattr(Path, "unlink", unlink)
    pruner = retention.Pruner(tmp_path, retention.Retention(max_mb=1e-6))
    pruner.prune(0.0)
    pruner.prune(0.0)                                    # within the day: not said again
    err = capsys.readouterr().err
    assert sum("cannot be removed by the retention" in line for line in err.splitlines()) == 2
    for path in stuck:
        assert err.count(f"{path}: cannot be removed") == 1


@pytest.mark.parametrize("policy", ["oql", "model-based"])
def test_max_mb_holds_at_every_instant_temp_files_included(tmp_path, monkeypatch, policy):
    """At max_mb = 5 a 40 robot-hour run peaked at 7.14 MB: a snapshot's temp file, the
    snapshot and three bases, the prune coming only after the cut. The service, in-process,
    with the state directory's size taken just before every file of it is renamed into place
    (the instant a temp file and the file it replaces are both there) and after every step:
    never over max_mb, through journal cuts, log rotations and removals."""
    import os
    import threading

    from test_service_abuse import InProcessService

    from maggie_hw.service.config import MB, Retention
    from maggie_hw.service.state import retention
    from maggie_hw.service.state.retention import state_size

    bound = 0.3 if policy == "oql" else 1.0        # what a model-based state cannot do without is more
    state = tmp_path / "state"
    peaks: list[int] = []
    commits = {"journal": 0, "log": 0, "removed": 0}
    lock = threading.Lock()
    real_replace, real_after = os.replace, retention.Upkeep.after_step

    def replace(src, dst, *args, **kwargs):
        if Path(dst).parent == state:
            with lock:
                peaks.append(state_size(state))
                commits["journal"] += Path(dst).name == "journal.jsonl"
                commits["log"] += Path(dst).name.startswith("decisions-")
        return real_replace(src, dst, *args, **kwargs)

    def after_step(self, *args, **kwargs):
        before = len(list(state.iterdir()))
        real_after(self, *args, **kwargs)
        with lock:
            peaks.append(state_size(state))
            commits["removed"] += len(list(state.iterdir())) < before

    monkeypatch.setattr(os, "replace", replace)
    monkeypatch.setattr(retention.Upkeep, "after_step", after_step)
    svc = InProcessService(tmp_path, policy=policy, retention=Retention(max_mb=bound))
    try:
        assert wait_until(lambda: commits["journal"] >= 3 and commits["log"] >= 2 and
                          commits["removed"] >= 2, timeout=240), commits
    finally:
        assert svc.stop() == 0
    assert len(peaks) > 20
    assert max(peaks) <= bound * MB, (max(peaks), commits)
