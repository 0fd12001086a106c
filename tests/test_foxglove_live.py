"""The running robot in Foxglove: a Foxglove WebSocket client on a time-scaled maggied gets
the server's info and channels, subscribes to /maggie/drives and /can/BATTERY_Status, and
each message is the decision log's (at robot time) or a frame the DBC decodes; a client that
never reads does not hold the robot up."""

from __future__ import annotations

import contextlib
import json
import socket
import struct

import pytest

from maggie_hw.codec import load_database
from maggie_hw.errors import ConfigFileError
from maggie_hw.service.config import load_config
from maggie_hw.service.doors.control_client import request
from maggie_hw.service.state.decision_log import DecisionLog

from service_helpers import Daemon, wait_until, write_config

ws_client = pytest.importorskip("websockets.sync.client")
SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]


def channels_until(ws, topics: set[str]) -> dict[str, dict]:
    """The channels advertised, read until every one of ``topics`` is."""
    seen: dict[str, dict] = {}
    while not topics <= set(seen):
        message = ws.recv(timeout=60)
        if isinstance(message, str):
            m = json.loads(message)
            if m["op"] == "advertise":
                seen.update({c["topic"]: c for c in m["channels"]})
    return seen


def test_a_foxglove_client_sees_the_robots_channels_live(tmp_path):
    config = write_config(tmp_path, time_scale="300")
    config.write_text(config.read_text() + '[maggied.foxglove]\naddress = "127.0.0.1:0"\n')
    sock = tmp_path / "ctl.sock"
    d = Daemon(config)
    drives, battery = [], []
    stack = contextlib.ExitStack()
    try:
        url = d.wait_for_each("maggied: ready", "maggied: foxglove at")["maggied: foxglove at"].split()[3]
        assert wait_until(lambda: request(sock, {"cmd": "status"})["status"]["doors"]["foxglove"] == url)
        with ws_client.connect(url, subprotocols=SUBPROTOCOLS, open_timeout=30) as ws:
            assert ws.subprotocol in SUBPROTOCOLS
            info = json.loads(ws.recv(timeout=30))
            assert info["op"] == "serverInfo" and info["name"] == "maggie lab"
            channels = channels_until(ws, {"/maggie/drives", "/maggie/step", "/can/BATTERY_Status",
                                           "/can/frames"})
            assert {"/maggie/states", "/maggie/readings", "/maggie/plans"} <= set(channels)
            schema = json.loads(channels["/maggie/drives"]["schema"])
            assert channels["/maggie/drives"]["encoding"] == "json"
            assert set(schema["properties"]) == {"boredom", "calm", "energy"}
            subscriptions = {1: "/maggie/drives", 2: "/can/BATTERY_Status"}
            ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                {"id": sid, "channelId": channels[topic]["id"]} for sid, topic in subscriptions.items()]}))
            # a second client that subscribes to everything and never reads a byte
            slow = stack.enter_context(ws_client.connect(url, subprotocols=SUBPROTOCOLS, open_timeout=30,
                                                         close_timeout=1))
            slow.socket.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
            slow_channels = channels_until(slow, {"/maggie/drives", "/can/frames"})
            slow.send(json.dumps({"op": "subscribe", "subscriptions": [
                {"id": i, "channelId": c["id"]} for i, c in enumerate(slow_channels.values())]}))
            before = request(sock, {"cmd": "status"})["status"]["updates"]
            while len(drives) < 8 or len(battery) < 3:
                message = ws.recv(timeout=60)
                if isinstance(message, bytes) and message[0] == 1:
                    _, sid, t = struct.unpack_from("<BIQ", message)
                    (drives if subscriptions[sid] == "/maggie/drives" else battery).append(
                        (t, json.loads(message[13:])))
            # the robot went on deciding while the slow client held its queue full
            assert wait_until(lambda: request(sock, {"cmd": "status"})["status"]["updates"] >= before + 3)
    finally:
        stack.close()
        assert d.terminate() == 0
    log = DecisionLog(tmp_path / "state" / "decisions.sqlite", create=False)
    try:
        by_time = {round(r["time_s"] * 1e9): r for r in log.rows()}
    finally:
        log.close()
    for t, message in drives:                        # each one a step's drives, at its robot time
        assert t in by_time and message == by_time[t]["drives"], (t, message)
    db = load_database()
    status = db.get_message_by_name("BATTERY_Status")
    for _, signals in battery:
        assert set(signals) == {s.name for s in status.signals}
        assert status.decode(status.encode(signals), decode_choices=False) == signals
    times = [t for t, _ in battery]
    assert times == sorted(times) and times[-1] <= max(by_time) + 600e9   # robot time, not wall


def test_foxglove_is_on_loopback_only(tmp_path):
    path = tmp_path / "maggied.toml"
    path.write_text('[maggied]\n[maggied.foxglove]\naddress = "0.0.0.0:8765"\n')
    with pytest.raises(ConfigFileError, match="loopback only"):
        load_config(path)
    path.write_text('[maggied]\n[maggied.foxglove]\n')
    assert str(load_config(path).foxglove) == "127.0.0.1:8765"


def test_the_shipped_layout_names_channels_and_fields_the_robot_serves(lab):
    """systemd/foxglove/maggie-layout.json (drives, Wb with the secure line, the states, the
    CAN channels): every topic and field a panel reads is one the robot serves."""
    from pathlib import Path

    from maggie_hw.service.readers.channels import STEP_FIELDS

    shipped = Path(__file__).parent.parent / "systemd" / "foxglove" / "maggie-layout.json"
    layout = json.loads(shipped.read_text())
    fields = {"/maggie/step": set(STEP_FIELDS), "/maggie/drives": {d.name for d in lab.drives},
              "/maggie/states": {o.name for o in lab.objects}}
    for m in load_database().messages:
        fields[f"/can/{m.name}"] = {s.name for s in m.signals}
    paths = [p["value"] for c in layout["configById"].values() for p in c.get("paths", [])]
    paths += [c["topicPath"] for c in layout["configById"].values() if "topicPath" in c]
    assert paths
    for path in paths:
        topic, _, field = path.partition(".")
        assert topic in fields and (not field or field in fields[topic]), path
    secure = layout["configById"]["Plot!wellbeing"]["referenceLines"][0]["value"]
    assert secure == lab.secure
