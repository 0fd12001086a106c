"""MCAP recordings, read back with the mcap library: every message equal to its source — a
decision-log row, a journal line, a CAN frame (raw and as cantools decodes it)."""

from __future__ import annotations

import json
import subprocess
import sys
from collections import defaultdict

import can
import pytest
from mcap.reader import make_reader

from maggie_hw.assembly.mcap_log import CanMcapLog
from maggie_hw.cli import main
from maggie_hw.codec import Codec, load_database
from maggie_hw.service.readers.channels import OBJECTS, STEP_FIELDS
from maggie_hw.service.readers.export import export
from maggie_hw.service.state.decision_log import DecisionLog
from maggie_hw.service.state.journal import journal_line


def read_mcap(path):
    """{topic: [(log_time, message), ...]}, the channels' schemas, the metadata records."""
    with open(path, "rb") as f:
        reader = make_reader(f)
        out, schemas = defaultdict(list), {}
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            out[channel.topic].append((message.log_time, json.loads(message.data)))
            schemas[channel.topic] = (schema.encoding, json.loads(schema.data), channel.message_encoding)
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        counts = {reader.get_summary().channels[c].topic: n
                  for c, n in reader.get_summary().statistics.channel_message_counts.items()}
    return out, schemas, meta, counts


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """A short lockstep run of the lab with its decision log and its frames in MCAP."""
    d = tmp_path_factory.mktemp("run")
    assert main(["run", "--lockstep", "--explore-hours", "0.3", "--exploit-hours", "0.2", "--quiet",
                 "--decision-log", str(d / "decisions.sqlite"), "--can-log", str(d / "frames.mcap")]) == 0
    return d


def test_every_decision_log_row_comes_back_from_its_messages(run, tmp_path):
    counts = export([run / "decisions.sqlite"], tmp_path / "steps.mcap")
    got, schemas, meta, listed = read_mcap(tmp_path / "steps.mcap")
    log = DecisionLog(run / "decisions.sqlite", create=False)
    try:
        rows = list(log.rows())
    finally:
        log.close()
    assert len(rows) > 20 and listed == counts and counts["/maggie/step"] == len(rows)
    readings = defaultdict(list)
    starts = {row["id"]: row["time_s"] for row in rows}
    for t, m in got["/maggie/readings"]:
        readings[m["step"]].append([m["level"], m["after_s"], m["reading"]])
        assert m["time_s"] == starts[m["step"]] + m["after_s"]
        assert t == max(round(m["time_s"] * 1e9), 0)               # at the reading's own time
    for i, row in enumerate(rows):
        t, step = got["/maggie/step"][i]
        rebuilt = dict(step)
        for col in OBJECTS:
            t_col, rebuilt[col] = got[f"/maggie/{col}"][i]
            assert t_col == t
        rebuilt["readings"] = readings.get(row["id"], [])
        assert rebuilt == row                                   # every column, exactly
        assert t == round(row["time_s"] * 1e9)
    assert set(STEP_FIELDS) | set(OBJECTS) | {"readings"} == set(rows[0])
    encoding, schema, message_encoding = schemas["/maggie/drives"]
    assert (encoding, message_encoding) == ("jsonschema", "json")
    assert set(schema["properties"]) == {"boredom", "calm", "energy"}
    assert "robot time" in meta["clocks"]["maggie"]


def test_plans_and_loads_come_from_the_journal_beside_the_log(run, tmp_path):
    log = tmp_path / "decisions.sqlite"
    log.write_bytes((run / "decisions.sqlite").read_bytes())
    plan = {"kind": "plan", "at": 3, "file": "plan-000002.npz", "sha256": "ab" * 32, "version": 2,
            "made_from": 17, "seconds": 0.5, "robot_s": 1234.5, "phase_after": "explore", "explore_s": 9.0,
            "estimates": [{"key": "drives.calm.growth_per_minute", "unit": "/min", "prior": 2.0,
                           "value": 2.01, "ci95": [1.9, 2.1], "count": 4}]}
    load = {"kind": "load", "at": 5, "file": "loaded-0001.npz", "source": "/tmp/t.npz", "sha256": "cd" * 32,
            "phase_after": "explore", "explore_s": 10.0, "robot_s": 2000.0}
    update = {"index": 0, "action": 1}
    lines = [journal_line(entry) for entry in ({"format": "x"}, update, plan, load)]
    (tmp_path / "journal.jsonl").write_bytes(b"".join(lines) + b"0000 torn")
    export([log], tmp_path / "run.mcap")
    got, _, _, _ = read_mcap(tmp_path / "run.mcap")
    (t, p), = got["/maggie/plans"]
    assert t == 1234_500_000_000 and p == {           # every field, as the journal line has it
        "version": 2, "at": 3, "made_from": 17, "seconds": 0.5, "file": "plan-000002.npz",
        "estimates": [{"key": "drives.calm.growth_per_minute", "unit": "/min", "prior": 2.0,
                       "value": 2.01, "ci95": [1.9, 2.1], "count": 4}]}
    (t, l_), = got["/maggie/loads"]
    assert t == 2000 * 10**9 and l_ == {"at": 5, "file": "loaded-0001.npz", "source": "/tmp/t.npz",
                                        "sha256": "cd" * 32}


def test_a_runs_frames_in_mcap_are_each_frame_raw_and_decoded_by_the_dbc(run):
    got, schemas, meta, counts = read_mcap(run / "frames.mcap")
    db = load_database()
    raw = got["/can/frames"]
    assert len(raw) > 100 and "python-can" in meta["clocks"]["can"]
    decoded_topics = [t for t in got if t != "/can/frames"]
    assert {"/can/BASE_Heartbeat", "/can/BATTERY_Status", "/can/PC_Heartbeat"} <= set(decoded_topics)
    by_time = defaultdict(list)
    for t, m in raw:
        by_time[t].append(m)
    for topic in decoded_topics:
        m = db.get_message_by_name(topic[5:])
        assert set(schemas[topic][1]["properties"]) == {s.name for s in m.signals}
        for t, signals in got[topic]:
            frames = [f for f in by_time[t] if f["arbitration_id"] == m.frame_id]
            assert frames, f"{topic} at {t} has no raw frame"
            assert any(m.decode(bytes.fromhex(f["data"]), decode_choices=False) == signals for f in frames)
    assert sum(counts[t] for t in decoded_topics) == len(raw)     # every frame of this run is known


def test_the_frame_log_keeps_what_the_dbc_does_not_know_raw_only(tmp_path):
    codec = Codec()
    hb = codec.message("PC_Heartbeat")
    sent = [can.Message(arbitration_id=hb.frame_id, data=hb.encode({s.name: 0 for s in hb.signals}),
                        is_extended_id=False, timestamp=10.0),
            can.Message(arbitration_id=0x7AB, data=b"\x01\x02", is_extended_id=False, timestamp=10.5),
            can.Message(arbitration_id=hb.frame_id, data=bytes(7), is_extended_id=False,
                        timestamp=11.0),                                 # wrong length
            can.Message(is_error_frame=True, timestamp=11.5),
            can.Message(arbitration_id=0x1ABCDEF0, data=b"\xff", is_extended_id=True, timestamp=12.0)]
    log = CanMcapLog(str(tmp_path / "f.mcap"))
    for msg in sent:
        log.on_message_received(msg)
    log.stop()
    got, _, _, _ = read_mcap(tmp_path / "f.mcap")
    assert [m for _, m in got["/can/frames"]] == [               # written out by hand, not by the code
        raw(10.0, 0x701, "00", 1), raw(10.5, 0x7AB, "0102", 2), raw(11.0, 0x701, "00" * 7, 7),
        raw(11.5, 0, "", 0, extended=True, error=True), raw(12.0, 0x1ABCDEF0, "ff", 1, extended=True)]
    assert [t for t, _ in got["/can/frames"]] == [10 * 10**9, 10_500_000_000, 11 * 10**9, 11_500_000_000,
                                                   12 * 10**9]
    assert list(got) == ["/can/frames", "/can/PC_Heartbeat"] and len(got["/can/PC_Heartbeat"]) == 1


def test_a_python_can_frame_log_exports_frame_for_frame(tmp_path):
    asc = tmp_path / "frames.asc"
    codec = Codec()
    hb = codec.message("BASE_Heartbeat")
    frames = [can.Message(arbitration_id=hb.frame_id, data=hb.encode({s.name: 0 for s in hb.signals}),
                          is_extended_id=False, timestamp=100.0 + i, channel=0) for i in range(5)]
    with can.Logger(str(asc)) as logger:
        for f in frames:
            logger.on_message_received(f)
    counts = export([asc], tmp_path / "frames.mcap")
    got, _, _, _ = read_mcap(tmp_path / "frames.mcap")
    assert counts == {"/can/frames": 5, "/can/BASE_Heartbeat": 5}
    # as python-can's .asc reader gives them back: times from the file's start, channel 0
    assert [m for _, m in got["/can/frames"]] == [raw(float(i), 0x702, "00", 1, channel=0) for i in range(5)]


def raw(timestamp, arbitration_id, data, dlc, extended=False, error=False, channel=None, rx=True):
    """A /can/frames message, field by field."""
    return {"timestamp": timestamp, "arbitration_id": arbitration_id, "is_extended_id": extended,
            "is_remote_frame": False, "is_error_frame": error, "dlc": dlc, "data": data,
            "channel": channel, "is_rx": rx, "robot_s": None}


def maggie(*args):
    return subprocess.run([sys.executable, "-m", "maggie_hw.cli", *args], capture_output=True, text=True,
                          timeout=120)


def test_export_says_in_one_line_what_is_wrong_and_leaves_nothing(run, tmp_path):
    junk = tmp_path / "junk.txt"
    junk.write_text("not a log\n")
    asc = tmp_path / "cut.asc"
    asc.write_text("date Thu Dec 17 17:00:00.000 2026\nbase hex  timestamps absolute\n"
                   "   1.000000 1  702             Rx   d 9 00 11 22\n")
    cases = [((str(tmp_path / "missing.sqlite"),), "no such file"),
             ((str(junk),), "neither a decision log nor a frame log"),
             ((str(junk), "-o", str(tmp_path / "x.bag")), "ends in .mcap"),
             ((str(asc),), "no frame could be read"),
             ((str(run / "decisions.sqlite"), "-o", str(tmp_path / "no" / "x.mcap")), "cannot write here")]
    for args, said in cases:
        r = maggie("export", *args)
        assert r.returncode == 2 and said in r.stderr and len(r.stderr.splitlines()) == 1, (args, r.stderr)
        assert "Traceback" not in r.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cut.asc", "junk.txt"]


def test_export_prints_its_channels(run, tmp_path):
    out = tmp_path / "steps.mcap"
    r = maggie("export", str(run / "decisions.sqlite"), "-o", str(out), "--json")
    assert r.returncode == 0, r.stderr
    said = json.loads(r.stdout)
    assert said["channels"] == read_mcap(out)[3] and said["bytes"] == out.stat().st_size


def test_a_lockstep_runs_frames_are_both_directions_at_robot_time(run):
    """In lockstep the frames carried wall time (0.21 s for 360 robot-s) and only what the
    robot received: now each has its robot time, the sent ones marked, and a skill's command
    is within its step of the decision log."""
    got, _, meta, _ = read_mcap(run / "frames.mcap")
    db = load_database()
    command = db.get_message_by_name("BASE_Command").frame_id
    raw = [m for _, m in got["/can/frames"]]
    assert {m["is_rx"] for m in raw} == {True, False} and "robot time" in meta["clocks"]["can"]
    assert all((t == max(round(m["robot_s"] * 1e9), 0)) for t, m in got["/can/frames"])
    sent = [m["robot_s"] for m in raw if not m["is_rx"] and m["arbitration_id"] == command]
    log = DecisionLog(run / "decisions.sqlite", create=False)
    try:
        rows = [r for r in log.rows() if r["action"] == "go_to_player" and r["status"] != "rejected"]
    finally:
        log.close()
    assert rows
    for r in rows:
        assert any(r["time_s"] - 1e-9 <= t <= r["time_s"] + r["duration_s"] for t in sent), r


def test_a_time_scaled_runs_log_and_one_read_before_robot_time_export(tmp_path, capsys):
    """A first reading taken before robot time 0 made a negative MCAP time: 'struct.error:
    argument out of range' for any time-scaled or slcan log. Both export: a time-scaled run's
    log, and a log whose first step's reading came 2 s before robot time 0 (at 0 in the file,
    its own time in the message)."""
    steps = tmp_path / "scaled.sqlite"
    assert main(["run", "--hours", "0.05", "--time-scale", "1000", "--quiet", "--json",
                 "--decision-log", str(steps)]) == 0
    capsys.readouterr()
    assert main(["export", str(steps), "--json"]) == 0
    with _log(steps) as log:
        rows = list(log.rows())
    assert json.loads(capsys.readouterr().out)["channels"]["/maggie/step"] == len(rows)
    early = tmp_path / "early.sqlite"
    made = DecisionLog(early, "lab", policy="oql")
    made.record({**{k: v for k, v in rows[0].items() if k != "id"}, "time_s": 0.0,
                 "readings": [["battery", -2.0, 99.5], ["battery", 1.0, 99.4]]})
    made.close()
    counts = export([early], tmp_path / "early.mcap")
    got, _, _, _ = read_mcap(tmp_path / "early.mcap")
    assert counts["/maggie/readings"] == 2
    assert [(t, m["time_s"]) for t, m in got["/maggie/readings"]] == [(0, -2.0), (10**9, 1.0)]


def _log(path):
    import contextlib
    return contextlib.closing(DecisionLog(path, create=False))


def test_signals_keep_the_dbcs_value_names_and_a_depletion_is_a_boolean(run, tmp_path):
    """The CAN signals' schemas said only ``"type": "number"`` (NavState, Location ... lost their
    names); ``depleted`` was an integer."""
    _, schemas, _, _ = read_mcap(run / "frames.mcap")
    nav = schemas["/can/BASE_Status"][1]["properties"]["NavState"]
    db = load_database()
    choices = db.get_message_by_name("BASE_Status").get_signal_by_name("NavState").choices
    assert nav["type"] == "integer"
    assert {(c["const"], c["title"]) for c in nav["oneOf"]} == {(int(v), str(n)) for v, n in choices.items()}
    assert {"const": 0, "title": str(choices[0])} in nav["oneOf"]
    level = schemas["/can/BATTERY_Status"][1]["properties"]
    assert all(p["type"] in ("number", "integer") for p in level.values())
    export([run / "decisions.sqlite"], tmp_path / "steps.mcap")
    got, schemas, _, _ = read_mcap(tmp_path / "steps.mcap")
    assert schemas["/maggie/step"][1]["properties"]["depleted"] == {"type": "boolean"}
    assert all(isinstance(m["depleted"], bool) for _, m in got["/maggie/step"])


def test_export_never_replaces_a_file_without_being_told(run, tmp_path):
    out = tmp_path / "steps.mcap"
    assert maggie("export", str(run / "decisions.sqlite"), "-o", str(out)).returncode == 0
    before = out.read_bytes()
    out.write_bytes(b"someone's recording")
    r = maggie("export", str(run / "decisions.sqlite"), "-o", str(out))
    assert r.returncode == 2 and "exists" in r.stderr and "--force" in r.stderr
    assert len(r.stderr.splitlines()) == 1 and out.read_bytes() == b"someone's recording"
    assert maggie("export", str(run / "decisions.sqlite"), "-o", str(out), "--force").returncode == 0
    assert out.read_bytes() == before
