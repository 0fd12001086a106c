"""Recordings in MCAP, the container the robotics toolchain reads (Foxglove, PlotJuggler, the
ROS 2 bag tools): typed JSON channels, each with its JSON Schema.

``JsonMcap`` is the writer every recording here goes through; ``CanMcapLog`` is the frame log
of a run (``maggie run --can-log run.mcap``), a ``can.Listener`` like python-can's own
loggers. Each frame is a message on ``/can/frames`` as it crossed the bus (id, flags, data
in hex) and, when the DBC knows it, on ``/can/<Message>`` with its signals decoded by
cantools (raw values scaled to physical units; choices left as numbers, so every field is
a number a plot can take). A frame the DBC does not know, or of the wrong length, is on
``/can/frames`` only.

Clocks, as the file's ``clocks`` metadata record states: in a run's own frame log a frame's
log time is robot time (``frame_log``), its python-can timestamp kept in the message; a frame
log exported afterwards is at its timestamps as the log gives them.
"""

from __future__ import annotations

import json
from typing import IO, Any, Protocol

import can
from cantools.database import Database
from mcap.writer import Writer

from maggie_hw import __version__
from maggie_hw.assembly.robot_timed import RobotTimed
from maggie_hw.codec import load_database
from maggie_hw.jsontext import strict_dumps

FRAME_SCHEMA = {
    "title": "maggie_hw.CanFrame", "type": "object",
    "properties": {
        "timestamp": {"type": "number", "description": "python-can's msg.timestamp, seconds"},
        "arbitration_id": {"type": "integer"}, "is_extended_id": {"type": "boolean"},
        "is_remote_frame": {"type": "boolean"}, "is_error_frame": {"type": "boolean"},
        "dlc": {"type": "integer"}, "data": {"type": "string", "description": "the payload, hex"},
        "channel": {"type": ["string", "integer", "null"]}, "is_rx": {"type": "boolean"},
        "robot_s": {"type": ["number", "null"], "description": "robot time (a run's own frame log)"},
    },
}
CAN_CLOCK = ("log_time of /can/* is the frame's timestamp as the log gives it (robot time in a log "
             "of maggie run --can-log; else the bus's clock, seconds since the epoch on the virtual "
             "and slcan interfaces), in ns; a time before 0 at 0")
RUN_CLOCK = ("log_time of /can/* is robot time (the decision log's time_s) in ns, a frame before "
             "robot time 0 (while the robot waited for its boards) at 0; each frame's robot_s is "
             "its robot time, its timestamp python-can's (the bus's clock); is_rx false: the robot "
             "sent it")


def ns(seconds: float) -> int:
    return round(seconds * 1e9)


def at(seconds: float) -> int:
    """A message's log time: ``seconds`` in ns, what came before 0 at 0 (MCAP's times are
    unsigned; the message carries its own time)."""
    return max(ns(seconds), 0)


class JsonMcap:
    """An MCAP file of JSON channels: a channel is made by its first message's topic."""

    def __init__(self, out: str | IO[bytes], clocks: dict[str, str], about: dict[str, str]) -> None:
        self.file = open(out, "wb") if isinstance(out, str) else out      # noqa: SIM115 (kept open)
        self.writer = Writer(self.file)
        self.writer.start(profile="", library=f"maggie-hw {__version__}")
        self.writer.add_metadata("clocks", clocks)
        self.writer.add_metadata("maggie-hw", about)
        self.channels: dict[str, int] = {}
        self.counts: dict[str, int] = {}

    def channel(self, topic: str, schema: dict[str, Any]) -> int:
        if topic not in self.channels:
            sid = self.writer.register_schema(name=schema["title"], encoding="jsonschema",
                                              data=json.dumps(schema).encode())
            self.channels[topic] = self.writer.register_channel(topic=topic, message_encoding="json",
                                                                schema_id=sid)
            self.counts[topic] = 0
        return self.channels[topic]

    def write(self, topic: str, schema: dict[str, Any], t_ns: int, message: dict[str, Any]) -> None:
        cid = self.channel(topic, schema)
        self.writer.add_message(channel_id=cid, log_time=t_ns, publish_time=t_ns,
                                sequence=self.counts[topic],
                                data=strict_dumps(message).encode())
        self.counts[topic] += 1

    def close(self) -> None:
        self.writer.finish()
        self.file.close()


def frame_message(msg: can.Message, robot_s: float | None = None) -> dict[str, Any]:
    return {"timestamp": msg.timestamp, "arbitration_id": msg.arbitration_id,
            "is_extended_id": msg.is_extended_id, "is_remote_frame": msg.is_remote_frame,
            "is_error_frame": msg.is_error_frame, "dlc": msg.dlc, "data": bytes(msg.data).hex(),
            "channel": msg.channel, "is_rx": msg.is_rx, "robot_s": robot_s}


def message_of(frame: dict[str, Any]) -> can.Message:
    """The frame ``frame_message`` made this of (a frame handed on as JSON)."""
    return can.Message(timestamp=float(frame["timestamp"]), arbitration_id=int(frame["arbitration_id"]),
                       is_extended_id=bool(frame["is_extended_id"]),
                       is_remote_frame=bool(frame["is_remote_frame"]),
                       is_error_frame=bool(frame["is_error_frame"]), dlc=int(frame["dlc"]),
                       data=bytes.fromhex(frame["data"]), channel=frame.get("channel"),
                       is_rx=bool(frame["is_rx"]), check=False)


def signal_schema(signal: Any) -> dict[str, Any]:
    """A DBC signal as JSON Schema: a number with its unit, or — where the DBC names its
    values (NavState, Location, NodeState ...) — an integer that is one of them, each
    ``const`` titled with its name (the value stays a number, for a plot)."""
    if not signal.choices:
        return {"type": "number", **({"description": signal.unit} if signal.unit else {})}
    named = sorted((int(v), str(n)) for v, n in signal.choices.items())
    return {"type": "integer", "description": ", ".join(f"{v} {n}" for v, n in named),
            "oneOf": [{"const": v, "title": n} for v, n in named]}


class MessageSink(Protocol):
    """Where typed JSON messages go: an MCAP file (``JsonMcap``) or a live view."""

    def write(self, topic: str, schema: dict[str, Any], t_ns: int, message: dict[str, Any]) -> None: ...


class CanFrames:
    """Writes frames to a JsonMcap: raw on /can/frames, decoded on /can/<Message>."""

    def __init__(self, out: MessageSink, db: Database | None = None) -> None:
        self.out = out
        self.db = db or load_database()
        self._by_id = {m.frame_id: m for m in self.db.messages}
        self._schemas: dict[str, dict[str, Any]] = {}

    def schema(self, name: str) -> dict[str, Any]:
        if name not in self._schemas:
            m = self.db.get_message_by_name(name)
            self._schemas[name] = {"title": f"maggie_hw.can.{name}", "type": "object", "properties": {
                s.name: signal_schema(s) for s in m.signals}}
        return self._schemas[name]

    def add(self, msg: can.Message, robot_s: float | None = None) -> None:
        """One frame, at ``robot_s`` (robot time) if given, else at its timestamp."""
        t = at(msg.timestamp if robot_s is None else robot_s)
        self.out.write("/can/frames", FRAME_SCHEMA, t, frame_message(msg, robot_s))
        m = None if msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id \
            else self._by_id.get(msg.arbitration_id)
        if m is None or len(msg.data) != m.length:
            return
        try:
            signals = m.decode(bytes(msg.data), decode_choices=False)
        except Exception:                     # cantools' own errors of a payload it cannot read
            return
        if not isinstance(signals, dict):
            return
        self.out.write(f"/can/{m.name}", self.schema(m.name), t, dict(signals))


class CanMcapLog(RobotTimed):
    """``--can-log run.mcap``: every frame of a run, raw and decoded, at robot time (see the module)."""

    def __init__(self, path: str) -> None:
        self.mcap = JsonMcap(path, {"can": RUN_CLOCK}, {"what": "the frames of a run"})
        self.frames = CanFrames(self.mcap)

    def log(self, msg: can.Message, robot_s: float | None) -> None:
        self.frames.add(msg, robot_s)

    def stop(self) -> None:
        self.mcap.close()
