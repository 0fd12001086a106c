"""The frame log of a run (``--can-log``): python-can's Logger, guarded.

A frame log is a listener on the same Notifier as the robot's drivers. An exception in a
listener ends the Notifier's receive thread — every board would be lost because a log file
could not take a frame (a full disk, a value its format cannot hold). The guard ends the log
with one warning instead, and the drivers go on.
"""

from __future__ import annotations

import sys

import can

from maggie_hw.errors import ConfigError


class GuardedLog(can.Listener):
    def __init__(self, logger: can.Listener, path: str) -> None:
        self.logger, self.path = logger, path
        self.frames = 0
        self.failed: Exception | None = None

    def on_message_received(self, msg: can.Message) -> None:
        if self.failed is not None:
            return
        try:
            self.logger.on_message_received(msg)
            self.frames += 1
        except Exception as exc:             # any writer's error ends the log, not the robot
            self.failed = exc
            print(f"maggie run: warning: --can-log {self.path}: stopped after {self.frames} frames: "
                  f"{type(exc).__name__}: {exc}", file=sys.stderr, flush=True)

    def on_error(self, exc: Exception) -> None:
        """Errors of the bus are the drivers' to report, not the log's."""

    def stop(self) -> None:
        self.logger.stop()


def open_frame_log(path: str) -> GuardedLog:
    """``can.Logger(path)`` (the format from the suffix), or MCAP for ``.mcap``, guarded;
    ConfigError if it cannot be."""
    try:
        if path.endswith(".mcap"):
            from maggie_hw.assembly.mcap_log import CanMcapLog
            return GuardedLog(CanMcapLog(path), path)
        return GuardedLog(can.Logger(path), path)
    except (ValueError, OSError, ImportError, NotImplementedError) as exc:
        raise ConfigError(f"--can-log {path}: {exc}") from None
