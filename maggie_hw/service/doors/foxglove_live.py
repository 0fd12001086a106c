"""The running robot in Foxglove: its channels live, over the Foxglove WebSocket protocol.

``maggie export`` made the robot's recordings open in Foxglove; an engineer debugging it
wants the same channels while it runs. With ``[maggied.foxglove]`` maggied serves them
with ``foxglove-sdk`` (Foxglove's own server, in Rust behind its Python binding: the
protocol as the app speaks it, each client's queue bounded and dropping its oldest for a
slow client, told to that client as a status message). The channels are ``maggie export``'s
— /maggie/step, drives, motivations, levels, states (before and after), readings, plans —
and /can/frames with one decoded channel per DBC message (``mcap_log.CanFrames``: the DBC's
value names in the schemas), the same JSON Schemas, robot time as the message time: one
recording and the live view read alike.

It runs in the doors process, fed from the robot's channel; /maggie/service says the
service's own state with each status (held, e-stopped, since when and by whom). Publishing
never waits for a viewer: a channel nobody subscribes to costs a check (``has_sinks``); a
subscribed one a JSON encoding and a copy into each client's queue. The protocol has no
access control of its own, so the server listens on loopback only (as ``foxglove_bridge``
does): open to the robot PC's users; from elsewhere, a tunnel (``ssh -L
8765:127.0.0.1:8765 robot``). The port configured is the front's (``foxglove_front``: caps,
deadlines and sizes); the SDK's server behind it has a loopback port of its own. The
subprotocol it speaks is foxglove-sdk's: ``foxglove.sdk.v1`` with foxglove-sdk 0.30.
"""

from __future__ import annotations

import contextlib
import threading
from typing import Any

from maggie_hw.assembly.mcap_log import CanFrames, message_of
from maggie_hw.errors import ConfigError, MaggieError
from maggie_hw.service.config import Address
from maggie_hw.service.doors.foxglove_front import FoxgloveFront
from maggie_hw.service.doors.limits import Refusals
from maggie_hw.service.readers.channels import (
    LOAD,
    OBJECTS,
    PLAN,
    READING,
    STEP,
    mark_message,
    object_schema,
    step_messages,
)

BACKLOG = 1024              # messages a client may fall behind before it loses the oldest


class FoxgloveLive:
    """A Foxglove WebSocket server of the robot's channels (``start``, ``stop``) behind its
    bounded front (``foxglove_front``), fed by the doors process from the robot's channel
    (``step``, ``mark``, ``frame``, ``service``)."""

    def __init__(self, address: Address, about: dict[str, Any], first_row: dict[str, Any],
                 refusals: Refusals | None = None) -> None:
        if not address.is_loopback:               # the configuration refuses it first
            raise ConfigError(f"[maggied.foxglove] address {address}: the Foxglove protocol has no "
                              "access control; it is served on loopback only")
        self.address, self.about = address, about
        self.refusals = refusals or Refusals("foxglove")
        self.url = ""
        self.published = 0
        self._schemas = {col: object_schema(col, first_row[col]) for col in OBJECTS}
        self._channels: dict[str, Any] = {}
        self._lock = threading.Lock()        # the doors' thread and the front's restart
        self._server: Any = None
        self._context: Any = None
        self.front: FoxgloveFront | None = None
        self.frames_sink = CanFrames(self)    # its schemas the DBC's, made as frames come

    def start(self) -> None:
        try:
            import foxglove
        except ImportError as exc:
            raise MaggieError(f"foxglove-sdk is not installed ({exc})") from None
        self._context = foxglove.Context()
        self._start_server()
        for topic, schema in (("/maggie/step", STEP), ("/maggie/readings", READING),
                              ("/maggie/plans", PLAN), ("/maggie/loads", LOAD), ("/maggie/service", SERVICE),
                              *((f"/maggie/{col}", s) for col, s in self._schemas.items())):
            self._channel(topic, schema)             # advertised from the start
        self.front = FoxgloveFront(self.address, self.upstream, self._start_server, self.refusals)
        try:
            self.front.start_serving()
        except MaggieError:
            self.stop()
            raise
        self.url = self.front.url

    def _start_server(self) -> None:
        """foxglove-sdk's server on a loopback port of its own (any free one), which only the
        front connects to; started again in place of one that stopped taking connections."""
        import foxglove
        with self._lock:
            if self._server is not None:
                with contextlib.suppress(Exception):
                    self._server.stop()
            try:
                self._server = foxglove.start_server(
                    name=f"maggie {self.about.get('scenario', '')}", host="127.0.0.1", port=0,
                    context=self._context, message_backlog_size=BACKLOG)
            except Exception as exc:                     # the SDK's own error
                self._server = None
                raise MaggieError(f"foxglove: cannot start its server: {exc}") from None

    def upstream(self) -> tuple[str, int]:
        with self._lock:
            return "127.0.0.1", 0 if self._server is None else int(self._server.port)

    def listening(self) -> bool:
        return self.front is not None and self.front.listening()

    def stop(self) -> None:
        if self.front is not None:
            self.front.stop_serving()
            self.front = None
        with self._lock:
            if self._server is not None:
                with contextlib.suppress(Exception):
                    self._server.stop()
                self._server = None

    # -- what the doors process feeds it ---------------------------------------------------------
    def step(self, row: dict[str, Any]) -> None:
        """A decision-log row, as it was written (with its id)."""
        for message in step_messages(row, self._schemas):
            self.write(*message)

    def mark(self, entry: dict[str, Any]) -> None:
        """A journal's plan or load line."""
        self.write(*mark_message(entry))

    def frame(self, frame: dict[str, Any]) -> None:
        """A frame on the robot's bus, as ``mcap_log.frame_message`` has it."""
        self.frames_sink.add(message_of(frame), frame.get("robot_s"))

    def service(self, status: dict[str, Any]) -> None:
        """The service's own state (held, e-stopped and since when), at its robot time."""
        if isinstance(status.get("robot_s"), int | float):
            self.write("/maggie/service", SERVICE, round(float(status["robot_s"]) * 1e9),
                       service_message(status))

    # -- the sink CanFrames and step_messages write to (JsonMcap's shape) ----------------------
    def write(self, topic: str, schema: dict[str, Any], t_ns: int, message: dict[str, Any]) -> None:
        channel = self._channel(topic, schema)
        if not channel.has_sinks():
            return
        channel.log(message, log_time=max(t_ns, 0))
        self.published += 1

    def _channel(self, topic: str, schema: dict[str, Any]) -> Any:
        with self._lock:
            channel = self._channels.get(topic)
            if channel is None:
                import foxglove
                channel = self._channels[topic] = foxglove.Channel(
                    topic, schema=schema, message_encoding="json", context=self._context)
            return channel


SERVICE = {"title": "maggie_hw.Service", "type": "object", "properties": {
    "state": {"type": "string"}, "problem": {"type": ["string", "null"]}, "paused": {"type": "boolean"},
    "estop": {"type": "boolean"}, "estop_by": {"type": ["string", "null"]},
    "estop_since_s": {"type": ["number", "null"], "description": "robot time the e-stop was engaged"}}}


def service_message(status: dict[str, Any]) -> dict[str, Any]:
    since = status.get("estop_since") or {}
    return {"state": str(status.get("state", "")), "problem": status.get("problem"),
            "paused": bool(status.get("paused")), "estop": bool(status.get("estop")),
            "estop_by": since.get("by"), "estop_since_s": since.get("robot_s")}
