"""A frame log that keeps both clocks: the base of the logs that know robot time (MCAP, the
doors' live frames), so that the guard of ``frame_log`` and the writers of ``mcap_log``
meet here rather than import each other."""

from __future__ import annotations

import can


class RobotTimed(can.Listener):
    """A log that keeps both clocks: ``log(frame, robot_s)``."""

    def log(self, msg: can.Message, robot_s: float | None) -> None:
        raise NotImplementedError

    def on_message_received(self, msg: can.Message) -> None:
        self.log(msg, None)
