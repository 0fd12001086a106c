"""The doors in a process of their own: the robot goes on deciding when it dies or stops
reading, and it comes back; the robot's feed to it drops and counts, never waits; Foxglove's
port is bounded (per address and in all, a handshake's time, a client message's size) and its
library's log is a line per kind; a door that stops listening is opened again; the metrics
say nothing before the robot has spoken."""

from __future__ import annotations

import dataclasses
import http.client
import json
import logging
import os
import signal
import socket
import subprocess
import sys
import time

import pytest

from maggie_hw.service.config import Address
from maggie_hw.service.doors import channel, foxglove_front
from maggie_hw.service.doors.control_client import request
from maggie_hw.service.doors.limits import Refusals
from maggie_hw.service.doors.supervisor import STUCK_S, DoorsPlan, DoorsProcess

from service_helpers import Daemon, running, wait_until, write_config

ws_client = pytest.importorskip("websockets.sync.client")
SUBPROTOCOLS = ["foxglove.sdk.v1"]


def a_plan(tmp_path, about=None, **doors) -> DoorsPlan:
    return DoorsPlan(control=str(tmp_path / "c.sock"), estop=str(tmp_path / "e.sock"),
                     state_dir=str(tmp_path), about=about or {}, **doors)


def status(sock) -> dict:
    return request(sock, {"cmd": "status"})["status"]


def test_the_robot_goes_on_deciding_when_the_doors_process_dies_and_its_doors_come_back(tmp_path):
    config = write_config(tmp_path, time_scale="300")
    config.write_text(config.read_text() + "".join(f'[maggied.{door}]\naddress = "127.0.0.1:0"\n'
                                                   for door in ("dashboard", "metrics", "foxglove")))
    sock = tmp_path / "ctl.sock"
    d = Daemon(config)
    try:
        d.wait_for_each("maggied: ready", "maggied: foxglove at")
        assert wait_until(lambda: all(status(sock)["doors"][n] for n in ("dashboard", "metrics", "foxglove")))
        doors = status(sock)["doors"]["process"]
        assert doors["running"] and doors["restarts"] == 0 and doors["pid"] != d.proc.pid
        os.kill(doors["pid"], signal.SIGKILL)
        before = status(sock)["updates"]
        assert wait_until(lambda: status(sock)["updates"] > before + 3)        # it goes on deciding
        assert wait_until(lambda: status(sock)["doors"]["process"]["restarts"] == 1)
        assert wait_until(lambda: all(status(sock)["doors"][n] for n in ("dashboard", "metrics", "foxglove")))
        again = status(sock)["doors"]
        assert again["process"]["pid"] != doors["pid"] and running(again["process"]["pid"])
        url = again["metrics"]
        host, port = url.removeprefix("http://").rstrip("/").rsplit(":", 1)
        conn = http.client.HTTPConnection(host, int(port), timeout=30)
        conn.request("GET", "/metrics")
        assert conn.getresponse().status == 200                   # its doors serve again
        conn.close()
    finally:
        assert d.terminate() == 0
    err = d.stderr_now()
    assert err.count("doors process: ended: exit -9; started again") == 1, err
    assert "Traceback" not in err
    assert not running(doors["pid"]) and not running(again["process"]["pid"])     # none left behind


def test_a_doors_process_that_stops_reading_is_started_again_and_the_feed_never_waits(tmp_path):
    """A doors process that reads nothing (hung): every publish is dropped and counted, never
    waited for; once its channel has been full for STUCK_S (of the supervisor's clock,
    stepped here), it is killed and started again."""
    clock = [0.0]
    lines: list[str] = []
    hung = [sys.executable, "-c", "import time\nwhile True: time.sleep(60)", "--"]
    plan = a_plan(tmp_path)
    doors = DoorsProcess(plan, lines.append, now=lambda: clock[0], command=hung)
    doors.start()
    try:
        first = doors.proc
        assert first is not None
        body = {"status": {"x": "y" * 8000}}
        while doors.feed is not None and doors.feed.behind_since is None:
            doors.publish("status", body)                          # until the kernel's queue is full
        sent = doors.feed.sent if doors.feed is not None else 0
        for _ in range(100):
            doors.publish("status", body)                          # each one dropped at once
        assert doors.status()["dropped"]["status"] == 1 + 100 and sent > 0   # the first that met it full too
        doors.poll()
        assert first.poll() is None and doors.restarts == 0        # not yet: a moment behind is no fault
        clock[0] += STUCK_S + 1
        doors.poll()
        assert first.poll() is not None and doors.restarts == 1
        assert lines == ["doors process: ended: it read nothing of its channel for 15 s, and was "
                         "killed; started again; the robot went on deciding"]
        doors.poll()                                               # lived long: started again at once
        assert doors.proc is not None and doors.proc is not first and doors.proc.poll() is None
    finally:
        if doors.proc is not None:
            doors.proc.kill()                                      # it would not end on its own
        doors.stop()


# -- Foxglove's port -----------------------------------------------------------------------------
@pytest.fixture
def live(monkeypatch):
    from maggie_hw.service.doors.foxglove_live import FoxgloveLive

    monkeypatch.setattr(foxglove_front, "HANDSHAKE_S", 1.0)
    lines: list[str] = []
    refusals = Refusals("foxglove", write=lines.append)
    example = {"drives": {"boredom": 0.0}, "motivations": {"fun": 0.0}, "levels": {"battery": 0.0},
               "states": {"player": ""}}
    example.update({f"{k}_after": v for k, v in example.items() if k != "motivations"})
    server = FoxgloveLive(Address("127.0.0.1", 0), {"scenario": "lab"}, example, refusals)
    server.start()
    try:
        yield server, refusals, lines
    finally:
        server.stop()


def connect(server, source="127.0.0.1"):
    host, port = server.url.removeprefix("ws://").rsplit(":", 1)
    return socket.create_connection((host, int(port)), timeout=30, source_address=(source, 0))


def closed(s) -> bool:
    s.settimeout(30)
    try:
        return s.recv(1) == b""
    except ConnectionResetError:
        return True


def test_foxglove_takes_a_bounded_number_of_connections_each_handshaking_in_time(live):
    server, refusals, lines = live
    held = [connect(server) for _ in range(foxglove_front.MAX_PER_PEER)]
    try:
        assert wait_until(lambda: server.front.clients == foxglove_front.MAX_PER_PEER)
        extra = connect(server)                                  # one address: at its cap
        assert closed(extra)
        other = connect(server, "127.0.0.2")                     # another address: let in
        for s in [*held, other]:                                 # none sends a handshake in time
            assert closed(s)
    finally:
        for s in held:
            s.close()
    assert refusals.counts["a connection from one address"] == 1
    assert refusals.counts["a slow client"] == foxglove_front.MAX_PER_PEER + 1
    assert len(lines) == 2                                       # one line per kind


def test_a_client_message_over_the_bound_closes_it_and_the_librarys_log_is_a_line_per_kind(live, capfd):
    from maggie_hw.service.doors.process import OneLinePerKind

    server, refusals, lines = live
    handler = OneLinePerKind()
    said: list[str] = []
    handler.refusals.write = said.append
    logging.getLogger().addHandler(handler)
    try:
        with ws_client.connect(server.url, subprotocols=SUBPROTOCOLS, open_timeout=30) as ws:
            assert json.loads(ws.recv(timeout=30))["op"] == "serverInfo"
            # 1,500 channels nobody has: the library logs an error for each
            ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                {"id": i, "channelId": 10_000 + i} for i in range(1500)]}))
            assert wait_until(lambda: handler.refusals.total() >= 1500)
        with ws_client.connect(server.url, subprotocols=SUBPROTOCOLS, open_timeout=30) as ws:
            ws.recv(timeout=30)
            # closed, however it says so: while the 3 MB still go out (a broken pipe), or after
            with pytest.raises(Exception):                         # noqa: B017
                ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                    {"id": i, "channelId": i} for i in range(100_000)]}))   # 3 MB: over the bound
                while True:
                    ws.recv(timeout=30)
    finally:
        logging.getLogger().removeHandler(handler)
    assert refusals.counts["a client message over the bound"] == 1
    unknown = [line for line in said if "unknown channel" in line]
    assert len(unknown) == 1 and len(said) <= 2, said               # 1,500 records: one line
    assert all(len(line) < 400 for line in said)
    assert "Traceback" not in capfd.readouterr().err


def test_foxglove_s_server_that_stops_taking_connections_is_started_again(live):
    server, refusals, lines = live
    with server._lock:
        server._server.stop()                                     # as after a flood of descriptors
    deadline = time.monotonic() + 60
    while True:                                                   # a client retries, as the app does
        try:
            with ws_client.connect(server.url, subprotocols=SUBPROTOCOLS, open_timeout=30) as ws:
                assert json.loads(ws.recv(timeout=30))["op"] == "serverInfo"
                break
        except Exception:                                         # noqa: BLE001 (the first is turned away)
            assert time.monotonic() < deadline
    assert server.front.restarts == 1
    assert sum("stopped taking connections" in line for line in lines) == 1


def test_a_door_that_stops_listening_is_said_and_opened_again(tmp_path, capfd):
    from maggie_hw.service.doors.process import Doors

    plan = a_plan(tmp_path, about={"scenario": "lab"}, metrics="127.0.0.1:0")
    doors = Doors(plan, channel.Inbox(socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)[0]))
    doors.open_all()
    try:
        door = doors.opened["metrics"]
        assert door.listening()
        door._loop.call_soon_threadsafe(door._server.close)       # its listener gone
        assert wait_until(lambda: not door.listening())
        doors.check()
        assert doors.opened["metrics"] is not door and doors.opened["metrics"].listening()
    finally:
        doors.close()
    err = capfd.readouterr().err
    assert err.count("stopped listening; opened again") == 1


def test_the_metrics_say_nothing_before_the_robot_has_spoken(tmp_path):
    from maggie_hw.service.doors.metrics import MetricsDoor, RobotCollector
    from maggie_hw.service.doors.robot_view import RobotView

    view = RobotView(tmp_path / "c.sock", tmp_path / "e.sock")
    door = MetricsDoor(Address("127.0.0.1", 0), RobotCollector(view.status, view.counters, tmp_path,
                                                                tmp_path / "journal.jsonl"), None)
    door.start_serving()
    try:
        host, port = door.url.removeprefix("http://").rstrip("/").rsplit(":", 1)

        def scrape():
            conn = http.client.HTTPConnection(host, int(port), timeout=30)
            conn.request("GET", "/metrics")
            r = conn.getresponse()
            try:
                return r.status, r.read().decode()
            finally:
                conn.close()
        assert scrape()[0] == 503                      # not a row of zeros a restart would show
        view.update({"status": {"updates": 1701, "robot_s": 7.0, "state": "estop", "estop": True},
                     "counters": {"skills": [["dance", "succeeded", 2]], "started": 1.5e9}})
        code, text = scrape()
        assert code == 200 and "maggie_updates_total 1701.0" in text and "maggie_estop 1.0" in text
        assert 'maggie_skills_total{action="dance",status="succeeded"} 2.0' in text
        assert "maggie_robot_start_time_seconds 1.5e+09" in text
    finally:
        door.stop_serving()


def test_the_doors_process_lowers_its_cpu_weight_and_ends_with_the_robots_channel(tmp_path):
    robot_end, doors_end = channel.channel_pair()
    proc = subprocess.Popen([sys.executable, "-m", "maggie_hw.service.doors.process", "--channel",
                             str(doors_end.fileno())], pass_fds=(doors_end.fileno(),),
                            stderr=subprocess.PIPE, text=True)
    doors_end.close()
    feed = channel.Feed(robot_end)
    plan = a_plan(tmp_path, metrics="127.0.0.1:0")
    assert feed.send("plan", dataclasses.asdict(plan))
    assert wait_until(lambda: any(kind == "report" for kind, _ in feed.reports()))
    from maggie_hw.service.doors.process import NICE
    assert os.getpriority(os.PRIO_PROCESS, proc.pid) >= os.getpriority(os.PRIO_PROCESS, 0) + NICE > 0
    feed.close()                                                   # the robot gone
    assert proc.wait(timeout=60) == 0
