"""Operating the service: the control socket, e-stop latching, systemd notifications,
the decision log's report and plots, and a torn journal tail."""

import json
import os
import socket
import stat

import pytest

from maggie_hw.cli import main
from maggie_hw.service.doors.control_client import request

from service_helpers import Daemon, run_to_end, wait_until, write_config


def ask(path, payload):
    return request(path, payload, timeout=10)


def status(path):
    return ask(path, {"cmd": "status"})["status"]


def updates(path):
    return status(path)["updates"]


def idle_for(sock, robot_s):
    """Wait until ``robot_s`` of robot time has passed on the service's clock."""
    start = status(sock)["robot_s"]
    assert wait_until(lambda: status(sock)["robot_s"] >= start + robot_s)


@pytest.fixture
def daemon(tmp_path):
    config = write_config(tmp_path, time_scale="500")
    d = Daemon(config)
    d.wait_for("maggied: ready")
    yield d, tmp_path / "ctl.sock", tmp_path / "state"
    if d.proc.poll() is None:
        assert d.terminate() == 0


def test_every_command_and_bad_requests(daemon):
    d, sock, state = daemon
    assert stat.S_IMODE(os.stat(sock).st_mode) == 0o660
    st = ask(sock, {"cmd": "status"})
    assert st["ok"] and st["status"]["boards"] == {"BASE": "ready", "BATTERY": "ready", "IR": "ready"}
    assert set(st["status"]["states"]) == {"player", "music", "dock"}
    assert ask(sock, {"cmd": "pause"}) == {"ok": True, "paused": True}
    assert wait_until(lambda: status(sock)["state"] == "paused")  # the running skill has ended
    n = updates(sock)
    idle_for(sock, 300.0)
    assert updates(sock) == n                         # and no other starts
    assert ask(sock, {"cmd": "resume"}) == {"ok": True, "paused": False}
    assert wait_until(lambda: updates(sock) > n)
    assert ask(sock, {"cmd": "phase", "phase": "exploit"}) == {"ok": True, "phase": "exploit"}
    assert ask(sock, {"cmd": "status"})["status"]["phase"] == "exploit"
    q = ask(sock, {"cmd": "qtable"})["qtable"]
    assert set(q) == {"player", "music", "dock"} and "go_to_player" in q["player"]["fun"]["far"]
    saved = ask(sock, {"cmd": "save"})
    assert saved["ok"] and saved["saved"].endswith("qtables.npz")
    # bad requests get an error reply; the service goes on
    bad = ask(sock, {"cmd": "phase", "phase": "dream"})
    assert not bad["ok"] and "explore" in bad["error"]
    assert ask(sock, {"cmd": "fly"})["error"].startswith("unknown command 'fly'")
    assert not ask(sock, ["status"])["ok"]
    with socket.socket(socket.AF_UNIX) as s:
        s.connect(str(sock))
        s.sendall(b"{not json\n")
        reply = json.loads(s.makefile().readline())
    assert not reply["ok"] and "malformed JSON" in reply["error"]
    with socket.socket(socket.AF_UNIX) as s:           # a client that vanishes mid-request
        s.connect(str(sock))
        s.sendall(b'{"cmd": "sta')
    with socket.socket(socket.AF_UNIX) as s:           # several requests on one connection
        s.connect(str(sock))
        s.sendall(b'{"cmd": "status"}\n{"cmd": "resume"}\n')
        f = s.makefile()
        assert json.loads(f.readline())["ok"] and json.loads(f.readline())["paused"] is False
    assert ask(sock, {"cmd": "status"})["ok"] and d.proc.poll() is None


def test_estop_latches_until_released(daemon):
    d, sock, state = daemon
    assert wait_until(lambda: updates(sock) > 2)
    # answered once the latch is on disk
    assert ask(sock, {"cmd": "estop", "by": "a test"}) == {"ok": True, "estop": True, "durable": True}
    latch = json.loads((state / "estop.json").read_text())
    assert latch["engaged"] and latch["by"].startswith("a test (via python")
    # the running skill is canceled (a status of between two skills is no proof of it)
    assert wait_until(lambda: status(sock)["estop"] and status(sock)["skill"] is None)
    st = status(sock)
    assert st["estop"] and st["state"] == "estop" and st["estop_since"]["by"] == latch["by"]
    n = st["updates"]
    idle_for(sock, 500.0)                              # no skill may start
    st = status(sock)
    assert st["updates"] == n and st["skill"] is None
    # a viewer (the dashboard's) watches: its release is refused by the robot itself
    refused = ask(sock, {"cmd": "release", "as": "viewer"})
    assert not refused["ok"] and "a viewer may watch" in refused["error"] and status(sock)["estop"]
    assert not ask(sock, {"cmd": "dashboard", "as": "viewer"})["ok"]       # nor learn the tokens
    assert ask(sock, {"cmd": "release"}) == {"ok": True, "estop": False}
    assert not json.loads((state / "estop.json").read_text())["engaged"]
    assert wait_until(lambda: updates(sock) > n)


def test_console_client(daemon, capsys):
    d, sock, state = daemon
    assert main(["console", "--socket", str(sock), "status", "--json"]) == 0
    st = json.loads(capsys.readouterr().out)["status"]
    assert st["phase"] == "explore"
    # not a terminal: one plain line per update
    assert main(["console", "--socket", str(sock), "watch", "--count", "2", "--interval", "0.1"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == 2 and all(" explore: dominant " in ln and " Wb " in ln and "boards BASE" in ln
                                   for ln in lines)
    assert main(["console", "--socket", str(sock), "watch", "--count", "1", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["phase"] == "explore"
    # one-shot commands answer in words; --json gives the reply
    assert main(["console", "--socket", str(sock), "phase", "exploit"]) == 0
    assert capsys.readouterr().out == "phase exploit\n"
    assert main(["console", "--socket", str(sock), "pause", "--json"]) == 0
    assert json.loads(capsys.readouterr().out) == {"ok": True, "paused": True}
    assert main(["console", "--socket", str(sock), "resume"]) == 0
    assert capsys.readouterr().out == "resumed\n"
    from rich.console import Console

    from maggie_hw.ui.console import status_view
    console = Console(width=100, record=True)
    console.print(status_view({**st, "skill": {"action": "dance", "state": "running", "progress": 0.5}}))
    text = console.export_text()
    bar_line = next(ln for ln in text.splitlines() if "skill dance" in ln)
    assert bar_line.rstrip().endswith("50 %") and "Wb" not in bar_line     # the bar ends its line
    assert main(["console", "--socket", str(sock), "phase", "sleep"]) == 2
    assert main(["console", "--socket", str(sock) + ".missing", "status"]) == 2
    assert "cannot reach maggied" in capsys.readouterr().err


def test_sigterm_stops_cleanly_and_notifies_systemd(tmp_path):
    notify = tmp_path / "notify.sock"
    sink = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sink.bind(str(notify))
    sink.settimeout(60)
    config = write_config(tmp_path, time_scale="500")
    d = Daemon(config, env={"NOTIFY_SOCKET": str(notify), "WATCHDOG_USEC": "200000"})
    messages = []
    while not any("READY=1" in m for m in messages):
        messages.append(sink.recv(4096).decode())
    ready = next(m for m in messages if "READY=1" in m)
    assert "STATUS=explore: dominant" in ready
    while sum("WATCHDOG=1" in m for m in messages) < 3:     # the socket's timeout is the ceiling
        messages.append(sink.recv(4096).decode())
    assert sum("WATCHDOG=1" in m for m in messages) >= 3
    assert any(m.startswith("STATUS=") and "skill" in m for m in messages)
    assert d.terminate() == 0
    sink.settimeout(0.5)
    try:
        while True:
            messages.append(sink.recv(4096).decode())
    except TimeoutError:
        pass
    assert "STOPPING=1" in messages
    out = d.drain()
    assert any(line.startswith("maggied: stopped at update") for line in out)
    sink.close()


def test_report_and_plots_from_a_short_log(tmp_path, capsys):
    config = write_config(tmp_path)
    done = run_to_end(config, "--hours", "1.0")
    assert done.returncode == 0, done.stderr
    log = tmp_path / "state" / "decisions.sqlite"
    assert main(["report", str(log), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    phase = out["results"][0]["phases"]["explore"]
    assert out["scenario"] == "lab" and phase["decisions"] > 20
    assert 0.0 <= phase["secure_fraction"] <= 1.0 and -11.5 <= phase["wellbeing_mean"] <= 20.0
    assert phase["hours"] == pytest.approx(1.0, abs=0.2)
    assert main(["report", str(log)]) == 0
    assert "| oql " in capsys.readouterr().out             # the policy the service ran
    plots = tmp_path / "plots"
    assert main(["plot", str(log), "-o", str(plots)]) == 0
    names = sorted(p.name for p in plots.iterdir())
    assert names == ["drives.png", "qvalues_fun.png", "qvalues_relax.png", "qvalues_survival.png",
                     "wellbeing.png"]
    for p in plots.iterdir():
        data = p.read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000
    assert main(["report", str(tmp_path / "none.sqlite")]) == 2


def test_torn_journal_tail_is_dropped_with_notice(tmp_path):
    config = write_config(tmp_path)
    assert run_to_end(config, "--hours", "0.2").returncode == 0
    journal = tmp_path / "state" / "journal.jsonl"
    (tmp_path / "state" / "qtables.npz").unlink()
    data = journal.read_bytes()
    complete = data.count(b"\n") - 1
    journal.write_bytes(data + b'0badc0de {"index": ')     # a write cut short by a crash
    done = run_to_end(config, "--hours", "0.3")
    assert done.returncode == 0, done.stderr
    assert "cut short by a crash" in done.stderr
    assert f"resumed at update {complete} ({complete} replayed" in done.stdout


def test_hours_count_from_the_start_of_this_run_not_of_the_state(tmp_path):
    """On a resumed state ``--hours 0.2`` stopped at once: it counted the state's total robot
    hours. It counts this run's: each of two runs of ``--hours 0.3`` on one state decides
    through most of its own 0.3 h, the second after the first's, over the service's lives.

    Read from the decision log, a row per step learned from or not (a journal line is an
    update only: on a loaded machine a time-scaled run's last skills may fail for the robot's
    own reasons, which nothing learns from). The bound is half the run, not all of it: the
    wall time before the first decision and after the last, times the time scale, is robot
    time no skill ran in; with the defect the second run decided nothing."""
    from maggie_hw.service.state.decision_log import DecisionLog
    config = write_config(tmp_path, time_scale="500")
    spans, seen = [], 0
    for _ in range(2):
        done = run_to_end(config, "--hours", "0.3")
        assert done.returncode == 0, done.stderr
        log = DecisionLog(tmp_path / "state" / "decisions.sqlite", create=False)
        try:
            rows = list(log.rows())[seen:]
        finally:
            log.close()
        seen += len(rows)
        assert rows, "this run decided nothing"
        spans.append((rows[0]["time_s"], rows[-1]["time_s"] + rows[-1]["duration_s"]))
    (start1, end1), (start2, end2) = spans
    assert end1 - start1 >= 0.15 * 3600 and end2 - start2 >= 0.15 * 3600, spans
    assert start2 >= end1 - 1e-6, spans                 # robot time goes on over the lives


def test_watch_into_a_pipe_writes_a_line_per_update_not_per_look(tmp_path, capsys):
    """Into a pipe it printed every 0.5 s whatever happened; the README says one line per
    update. Three lines, looked for every 20 ms, are three different updates (or states)."""
    from maggie_hw.cli import main
    d = Daemon(write_config(tmp_path, time_scale="50"))
    try:
        d.wait_for("maggied: ready")
        capsys.readouterr()
        assert main(["console", "--socket", str(tmp_path / "ctl.sock"), "watch", "--count", "3",
                     "--interval", "0.02", "--json"]) == 0
        lines = [json.loads(x) for x in capsys.readouterr().out.splitlines()]
    finally:
        assert d.terminate() == 0
    seen = [(st["updates"], st["state"], st["problem"]) for st in lines]
    assert len(seen) == 3 and len(set(seen)) == 3, seen


def test_robot_time_goes_on_over_three_lives_in_the_status_the_log_and_the_journal(tmp_path):
    """``status.robot_s`` counted each life from 0 while the decision log and the journal
    counted all lives: after a restart nothing an operator saw matched the logs. Over three
    lives the status, the log's rows and the journal's lines speak one time: a status taken
    once update N is durable is at or after the end of update N's step (and the next life's
    first step starts at or after the last one's end), and each life starts where the last
    one ended."""
    from maggie_hw.service.state.decision_log import DecisionLog

    from service_helpers import journal_entries
    config = write_config(tmp_path, time_scale="500")
    sock, state = tmp_path / "ctl.sock", tmp_path / "state"
    seen = []                                    # (durable update, status robot_s) per life
    for _ in range(3):
        d = Daemon(config, "--print-updates")
        d.wait_for("maggied: ready")
        n = int(d.wait_for("durable ").split()[1])
        # the status of update n itself (the line comes before the loop publishes it: read at
        # once, under load, the status was the step's before, 0.122 against 61.07)
        assert wait_until(lambda: status(sock)["updates"] > n)  # noqa: B023 (waited for here)
        seen.append((n, status(sock)["robot_s"]))
        assert d.terminate() == 0
    log = DecisionLog(state / "decisions.sqlite", create=False)
    try:
        rows = {r["update_index"]: r for r in log.rows() if r["update_index"] is not None}
        ends = [r["time_s"] + r["duration_s"] for r in log.rows()]
        starts = [r["time_s"] for r in log.rows()]
        ids = [r["id"] for r in log.rows()]
    finally:
        log.close()
    assert all(b >= a - 1e-6 for a, b in zip(ends, starts[1:])), "a step starts before the last ended"
    for n, robot_s in seen:
        end = rows[n]["time_s"] + rows[n]["duration_s"]
        assert robot_s >= end - 1e-6, (n, robot_s, end)
    assert seen[2][1] > seen[1][1] > seen[0][1]
    # each update's line: at or after its step's end (the clock read once the step ended) and
    # at or before the next step's start (under load, a read far after the end: the last
    # line was 0.84 robot-s past its step's end, and past the log's last row)
    journal = journal_entries(state / "journal.jsonl")
    assert [e["robot_s"] for e in journal] == sorted(e["robot_s"] for e in journal)
    for e in journal:
        row = rows[e["index"]]
        assert e["robot_s"] >= row["time_s"] + row["duration_s"] - 1e-6, e["index"]
        after = [t for i, t in zip(ids, starts) if i > row["id"]]
        assert not after or e["robot_s"] <= after[0] + 1e-6, e["index"]


def test_the_service_says_out_loud_what_the_world_did_that_its_scenario_forbids(tmp_path, capsys,
                                                                                 monkeypatch):
    """The service's boards in a world where going to the player starts the music, the robot
    told the lab (the configuration refuses such a world: here the emulated boards are put in
    it by hand, as a real robot's world would be). The move is said on stderr once, counted in
    the status (the console's and the dashboard's) with when it was first seen, and each step
    that saw it carries it in the decision log; the robot goes on."""
    from pathlib import Path

    from test_service_abuse import InProcessService

    from maggie_hw.assembly import session
    from maggie_hw.scenario import load_scenario
    from maggie_hw.service.readers.log_set import LogSet

    other = load_scenario(str(Path(__file__).parent / "scenarios" / "lab_music_on_arrival.toml"))
    real = session.open_virtual_lab
    monkeypatch.setattr(session, "open_virtual_lab",
                        lambda world, clock, seed: real(other, clock, seed))
    svc = InProcessService(tmp_path)
    key = ("music", "not_listening", "listening", "go_to_player")
    try:
        assert wait_until(lambda: any((u["object"], u["from"], u["to"], u["during"]) == key
                                      for u in status(svc.socket)["unexpected"]), timeout=120)
        seen = next(u for u in status(svc.socket)["unexpected"] if u["object"] == "music")
        assert seen["count"] >= 1 and seen["first_s"] > 0
        at = status(svc.socket)["updates"]
        assert wait_until(lambda: status(svc.socket)["updates"] >= at + 3)        # it goes on
    finally:
        assert svc.stop() == 0
    err = capsys.readouterr().err
    assert err.count("says it cannot: music not_listening -> listening during go_to_player") == 1
    with LogSet([tmp_path / "state"], say=False) as log:
        marked = [r for r in log.rows() if r["unexpected"]]
    assert marked and all(m == list(key) for r in marked for m in r["unexpected"])
    assert {r["action"] for r in marked} == {"go_to_player"}
