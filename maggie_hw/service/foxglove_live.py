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

Publishing never waits for a viewer: a channel nobody subscribes to costs a check
(``has_sinks``); a subscribed one a JSON encoding and a copy into each client's queue. The
protocol has no access control of its own, so the server listens on loopback only (as
``foxglove_bridge`` does): open to the robot PC's users; from elsewhere, a tunnel
(``ssh -L 8765:127.0.0.1:8765 robot``).
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import Any

import can

from maggie_hw.assembly.frame_log import GuardedLog, RobotTimed
from maggie_hw.assembly.mcap_log import CanFrames
from maggie_hw.errors import ConfigError, MaggieError
from maggie_hw.service.config import Address
from maggie_hw.service.export import OBJECTS, mark_message, object_schema, step_messages

BACKLOG = 1024              # messages a client may fall behind before it loses the oldest


class FoxgloveLive:
    """A Foxglove WebSocket server of the robot's channels (``start``, ``stop``), fed by the
    service's loop (``step``, ``plan``) and the bus's Notifier (``frames``)."""

    def __init__(self, address: Address, about: dict[str, Any], first_row: dict[str, Any]) -> None:
        if not address.is_loopback:               # the configuration refuses it first
            raise ConfigError(f"[maggied.foxglove] address {address}: the Foxglove protocol has no "
                              "access control; it is served on loopback only")
        self.address, self.about = address, about
        self.url = ""
        self.published = 0
        self._schemas = {col: object_schema(col, first_row[col]) for col in OBJECTS}
        self._channels: dict[str, Any] = {}
        self._lock = threading.Lock()        # the loop's thread and the Notifier's
        self._server: Any = None
        self._context: Any = None

    def start(self) -> None:
        try:
            import foxglove
        except ImportError as exc:
            raise MaggieError(f"foxglove-sdk is not installed ({exc})") from None
        self._context = foxglove.Context()
        try:
            self._server = foxglove.start_server(
                name=f"maggie {self.about.get('scenario', '')}", host=self.address.host,
                port=self.address.port, context=self._context, message_backlog_size=BACKLOG)
        except Exception as exc:                     # the SDK's own error of a port taken
            raise MaggieError(f"foxglove at {self.address}: cannot listen there: {exc}") from None
        self.url = f"ws://{self.address.host}:{self._server.port}"
        from maggie_hw.service.export import LOAD, PLAN, READING, STEP
        for topic, schema in (("/maggie/step", STEP), ("/maggie/readings", READING),
                              ("/maggie/plans", PLAN), ("/maggie/loads", LOAD),
                              *((f"/maggie/{col}", s) for col, s in self._schemas.items())):
            self._channel(topic, schema)             # advertised from the start
        self.frames_sink = CanFrames(self)           # its schemas the DBC's, made as frames come

    def stop(self) -> None:
        if self._server is not None:
            self._server.stop()
            self._server = None

    # -- what the service feeds it -------------------------------------------------------------
    def step(self, row: dict[str, Any]) -> None:
        """A decision-log row, as it was written (with its id)."""
        for message in step_messages(row, self._schemas):
            self.write(*message)

    def mark(self, entry: dict[str, Any]) -> None:
        """A journal's plan or load line."""
        self.write(*mark_message(entry))

    def frames(self, clock_now: Callable[[], float]) -> GuardedLog:
        """A listener for the robot's Notifier (and, as ``sent``, its own frames), at robot
        time once bound to the robot (``GuardedLog.bind``); a frame it cannot take ends the
        live frames, never the drivers."""
        return GuardedLog(_LiveFrames(self), "foxglove", clock_now,
                          said_as="maggied: warning: foxglove's /can channels")

    # -- the sink CanFrames and step_messages write to (JsonMcap's shape) ----------------------
    def write(self, topic: str, schema: dict[str, Any], t_ns: int, message: dict[str, Any]) -> None:
        channel = self._channel(topic, schema)
        if not channel.has_sinks():
            return
        channel.log(message, log_time=t_ns)
        self.published += 1

    def _channel(self, topic: str, schema: dict[str, Any]) -> Any:
        with self._lock:
            channel = self._channels.get(topic)
            if channel is None:
                import foxglove
                channel = self._channels[topic] = foxglove.Channel(
                    topic, schema=schema, message_encoding="json", context=self._context)
            return channel


class _LiveFrames(RobotTimed):
    def __init__(self, live: FoxgloveLive) -> None:
        self.live = live

    def log(self, msg: can.Message, robot_s: float | None) -> None:
        self.live.frames_sink.add(msg, robot_s)

    def stop(self) -> None:
        pass

