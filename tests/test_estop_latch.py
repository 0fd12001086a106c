"""The e-stop, the service's first duty: latched on disk before it is answered, by every
door, before the boards are up as after; a restart — SIGKILL, SIGTERM, ``--fresh`` — starts
held, says so first, halts the base and starts no skill; only an operator's release clears
it. And robot time never goes back over a held span, whatever ends the life.

Each life of the service is a real, time-scaled ``maggied``; what it did is read back from
its own files: the decision log (no step begun after the e-stop's robot time, the e-stop
among its acts), its frame log (``--can-log``: a halt to the base, and no go-to), the latch.
"""

from __future__ import annotations

import errno
import json
import os
import sqlite3
import subprocess
import sys
from contextlib import closing
from pathlib import Path

import can
import pytest

from maggie_hw.codec import load_database
from maggie_hw.errors import StateWriteError
from maggie_hw.service.doors.control_client import request
from maggie_hw.service.doors.estop import estop_socket_path, send_estop
from maggie_hw.service.state.estop_latch import FORMAT, EstopLatch

from service_helpers import Daemon, wait_until, write_config

BASE_COMMAND = load_database().get_message_by_name("BASE_Command")


def status(sock: Path) -> dict:
    return request(sock, {"cmd": "status"})["status"]


def base_commands(frame_log: Path) -> list[str]:
    """The commands the robot sent its base (halt, go_to, dance), in order."""
    out = []
    for msg in can.LogReader(str(frame_log)):
        if msg.arbitration_id == BASE_COMMAND.frame_id and not msg.is_rx:
            out.append(str(BASE_COMMAND.decode(bytes(msg.data))["Command"]))
    return out


def steps_begun_after(state: Path, robot_s: float) -> int:
    with closing(sqlite3.connect(state / "decisions.sqlite")) as db:
        return db.execute("SELECT COUNT(*) FROM steps WHERE time_s > ?", (robot_s,)).fetchone()[0]


def acts(state: Path) -> list[tuple[str, str]]:
    with closing(sqlite3.connect(state / "decisions.sqlite")) as db:
        return db.execute("SELECT act, by FROM acts ORDER BY id").fetchall()


def held_for(sock: Path, robot_s: float) -> dict:
    """The status once ``robot_s`` of robot time has passed since now, held or not."""
    start = status(sock)["robot_s"]
    assert wait_until(lambda: status(sock)["robot_s"] >= start + robot_s)
    return status(sock)


def latched_life(config: Path, log: Path, *extra: str) -> tuple[Daemon, dict]:
    """A life that must start latched: its first word says so, it is ready, held."""
    d = Daemon(config, "--can-log", str(log), *extra)
    d.wait_for("maggied: ready")
    sock = config.parent / "ctl.sock"
    st = held_for(sock, 120.0)                     # two robot minutes: a skill would have begun
    return d, st


def test_a_latched_estop_survives_sigkill_sigterm_and_fresh_and_only_an_operator_clears_it(tmp_path):
    config = write_config(tmp_path, time_scale="200")
    sock, state = tmp_path / "ctl.sock", tmp_path / "state"
    d = Daemon(config)
    d.wait_for("maggied: ready")
    assert wait_until(lambda: status(sock)["updates"] >= 2)
    reply = send_estop(estop_socket_path(sock), by="a test")
    assert reply == {"ok": True, "estop": True, "durable": True}
    latch = json.loads((state / "estop.json").read_text())     # on disk before the answer
    assert latch["engaged"] and latch["by"].startswith("the e-stop socket: a test (python")
    since = latch["robot_s"]
    d.kill()

    # after a SIGKILL, after a crash loop (killed as it starts, again and again), after SIGTERM,
    # --fresh; each life checked is stopped by SIGTERM, so that its frame log is whole
    for n, (crashes, extra) in enumerate(((0, ()), (2, ()), (0, ("--fresh",)))):
        for _ in range(crashes):
            crashing = Daemon(config)
            crashing.wait_for("maggied ")                   # its state opened, its boards not yet up
            crashing.kill()
        log = tmp_path / f"frames-{n}.log"
        d, st = latched_life(config, log, *extra)
        try:
            assert st["state"] == "estop" and st["estop"] and st["skill"] is None
            assert st["estop_since"]["by"] == latch["by"] and st["estop_since"]["robot_s"] == since
        finally:
            assert d.terminate() == 0
        said_first = d.proc.stderr.readline()
        assert said_first.startswith("maggied: e-stop latched since robot time "), said_first
        assert steps_begun_after(state, since) == 0
        commands = base_commands(log)
        assert "halt" in commands and "go_to" not in commands and "dance" not in commands, commands
    assert json.loads((state / "estop.json").read_text())["engaged"]          # --fresh kept it
    assert [a for a, _ in acts(state)] == []           # --fresh: a new decision log, no acts yet

    d = Daemon(config)
    try:
        d.wait_for("maggied: ready")
        refused = request(sock, {"cmd": "release", "as": "viewer"})
        assert not refused["ok"] and status(sock)["estop"]
        assert request(sock, {"cmd": "release", "by": "the operator"}) == {"ok": True, "estop": False}
        assert wait_until(lambda: status(sock)["updates"] >= 1)               # it decides again
    finally:
        assert d.terminate() == 0
    assert not json.loads((state / "estop.json").read_text())["engaged"]
    assert acts(state)[-1][0] == "release" and acts(state)[-1][1].startswith("the operator (via python")


def test_robot_time_goes_on_over_a_held_span_whatever_ends_the_life(tmp_path):
    """A SIGTERM after a 6 s pause began the next life 5.7 robot-hours back: a held robot's
    time was written nowhere. Each life's status begins where the last one's left off, and
    the decision log's steps follow one another over every life."""
    config = write_config(tmp_path, time_scale="500")
    sock, state = tmp_path / "ctl.sock", tmp_path / "state"
    seen: list[float] = []
    lives = (("pause", "terminate"), ("pause", "kill"), ("estop", "kill"), ("", ""))
    for hold, end in lives:
        d = Daemon(config)
        try:
            d.wait_for("maggied: ready")
            first = status(sock)["robot_s"]
            assert not seen or first >= seen[-1], (first, seen)
            if not hold:
                break
            if status(sock)["estop"]:                            # latched by the last life
                assert request(sock, {"cmd": "release"})["ok"]
            before = status(sock)["updates"]
            assert wait_until(lambda: status(sock)["updates"] > before)  # noqa: B023 (waited here)
            if hold == "estop":
                send_estop(estop_socket_path(sock))
            else:
                request(sock, {"cmd": hold})
            seen.append(held_for(sock, 600.0)["robot_s"])        # ten robot minutes held
        finally:
            if end == "kill":
                d.kill()
            else:
                assert d.terminate() == 0
    with closing(sqlite3.connect(state / "decisions.sqlite")) as db:
        spans = db.execute("SELECT time_s, time_s + duration_s FROM steps ORDER BY id").fetchall()
    assert all(a[1] <= b[0] + 1e-6 for a, b in zip(spans, spans[1:])), spans


def test_an_estop_before_the_boards_are_up_holds_once_they_are(tmp_path):
    """The e-stop's datagram, sent while the service waits for boards that are not there yet,
    is latched; the boards come (started late, in another process, over python-can's
    udp_multicast) and the robot starts held, the base told to halt, no go-to sent."""
    from maggie_hw.cli.hardware_sim import UDP_GROUP

    group = UDP_GROUP.rsplit(".", 1)[0] + ".77"                 # apart from the other tests' boards
    # the boards may be a while coming on a loaded machine: a minute, not the 10 s default
    config = write_config(tmp_path, hardware='"can"', time_scale="1", boards_timeout="60")
    config.write_text(config.read_text() + f'[maggied.bus]\ninterface = "udp_multicast"\n'
                                           f'channel = "{group}"\n')
    sock, state, log = tmp_path / "ctl.sock", tmp_path / "state", tmp_path / "frames.log"
    d = Daemon(config, "--can-log", str(log))
    boards = None
    try:
        d.wait_for("maggied ")                                  # its state is open: the boards next
        assert wait_until(lambda: estop_socket_path(sock).exists())
        assert wait_until(lambda: status(sock)["state"] == "waiting for boards")
        assert send_estop(estop_socket_path(sock), by="before the boards")["durable"] is True
        st = status(sock)
        assert st["estop"] and st["state"] == "estop"
        boards = subprocess.Popen([sys.executable, "-m", "maggie_hw.cli", "hardware-sim", "-i",
                                   "udp_multicast", "-c", group],
                                  stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        d.wait_for("maggied: ready")
        st = status(sock)
        assert st["state"] == "estop" and st["skill"] is None
    finally:
        rc = d.terminate()
        if boards is not None:
            boards.terminate()
            boards.wait(timeout=30)
    assert rc == 0
    assert steps_begun_after(state, -1.0) == 0
    commands = base_commands(log)
    assert "halt" in commands and "go_to" not in commands, commands
    assert acts(state) and acts(state)[0][0] == "estop" and "before the boards" in acts(state)[0][1]


# -- the latch itself --------------------------------------------------------------------------
def test_the_latch_is_fail_safe_a_file_it_cannot_read_is_latched(tmp_path):
    latch = EstopLatch(tmp_path)
    assert latch.load() is None                                  # never engaged
    assert latch.engage("console pid 1 uid 0", 12.5) is None
    assert latch.engage("another", 99.0) is None                 # the first one's time and author stay
    again = EstopLatch(tmp_path).load()
    assert again is not None and (again.by, again.robot_s) == ("console pid 1 uid 0", 12.5)
    (tmp_path / "estop.json").write_text('{"format": "maggie-hw e-stop latch 9", "engaged": false}\n')
    unknown = EstopLatch(tmp_path)
    assert unknown.load() is not None and "taken as an e-stop latched" in unknown.problem
    (tmp_path / "estop.json").write_bytes(b"\x00\x01garbage")
    assert EstopLatch(tmp_path).load() is not None
    unknown.release("the operator")                              # a release writes a good file
    assert EstopLatch(tmp_path).load() is None
    assert json.loads((tmp_path / "estop.json").read_text())["format"] == FORMAT


def test_an_estop_that_cannot_be_written_is_engaged_all_the_same_and_a_release_is_refused(
        tmp_path, monkeypatch):
    from maggie_hw.service.state import estop_latch

    latch = EstopLatch(tmp_path)
    latch.load()

    def full(*args, **kwargs):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
    monkeypatch.setattr(estop_latch, "atomic_write_bytes", full)
    problem = latch.engage("console", 1.0)
    assert problem is not None and "a restart would not hold it" in problem
    assert latch.engaged is not None and not latch.durable
    with pytest.raises(StateWriteError, match="stays latched"):
        latch.release("the operator")
    assert latch.engaged is not None


def test_the_console_says_since_when_and_by_whom_and_whether_a_restart_keeps_it():
    from maggie_hw.ui.console import estop_said

    assert estop_said({"estop": False}) == ""
    said = estop_said({"estop": True, "estop_since": {"robot_s": 7200.0, "by": "the e-stop socket: maggie "
                                                      "pid 7 uid 0", "durable": True}})
    assert said.startswith("E-STOP ENGAGED since robot time 2.000 h by the e-stop socket: maggie pid 7")
    assert "NOT on disk" in estop_said({"estop": True, "estop_since": {"robot_s": None, "by": "x",
                                                                        "durable": False}})
