"""The doors process: the dashboard, the metrics and Foxglove, apart from the robot's loop.

    python -m maggie_hw.service.doors.process --channel FD     (started by maggied, never by hand)

The robot process (``maggied``) starts it and hands it one end of a channel (``channel``),
whose first message is its plan (``supervisor.DoorsPlan``). It lowers its own CPU weight
(``nice`` ``NICE``: on a busy PC the robot's loop is served first), opens every door the plan
names — one that cannot listen is said and reported, the others are served anyway — and then
lives on the channel: each status, step, plan and batch of frames the robot publishes goes
to the doors that show it. Every ``REPORT_S`` it tells the robot which doors listen now; every
``CHECK_S`` it looks whether each still does, and opens one again that stopped (said once).
It ends when the robot closes its end (the robot stopped, or died).

Whatever a crowd does at these doors costs this process's CPU, memory and descriptors, never
the robot's. What it writes on stderr goes through one rate-limited handler: a line per kind
at most once a minute with the count since (the libraries' own logs included: aiohttp's,
asyncio's, foxglove-sdk's), each line cut to ``MAX_LINE`` characters.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import os
import signal
import socket
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from maggie_hw import logs
from maggie_hw.errors import MaggieError
from maggie_hw.service.config import Address, parse_address
from maggie_hw.service.doors.channel import Inbox
from maggie_hw.service.doors.limits import REPEAT_S, Refusals
from maggie_hw.service.doors.robot_view import RobotView
from maggie_hw.service.doors.supervisor import DoorsPlan
from maggie_hw.service.doors.tokens import Tokens

NICE = 3                     # CPU weight 526 against the robot's 1024: about half (nice 10's 110
                             # starved the dashboard's E-STOP beside four CPU-bound processes)
REPORT_S = 1.0
CHECK_S = 5.0
MAX_LINE = 300
logger = logging.getLogger("maggie_hw.service.doors.process")     # __main__ when run with -m


class OneLinePerKind(logging.Handler):
    """The libraries' logs (aiohttp's, asyncio's, foxglove-sdk's), routed through the doors'
    one rate limit (:class:`Refusals`): one line per logger and level, at most once every
    ``REPEAT_S`` with the count since, cut to ``MAX_LINE`` (a client's bytes echoed in a log
    message are the client's, not a reason to flood the journal)."""

    def __init__(self) -> None:
        super().__init__(logging.WARNING)
        self.refusals = Refusals("doors", repeat_s=REPEAT_S, verb="")

    def emit(self, record: logging.LogRecord) -> None:
        try:
            message = record.getMessage().strip().splitlines()
        except Exception:                   # a record that does not format: said as such
            message = [repr(record.msg)]
        text = message[0] if message else ""
        if len(text) > MAX_LINE:
            text = text[:MAX_LINE - 1] + "…"
        self.refusals.refuse(f"{record.name} {record.levelname.lower()}", text)


class Doors:
    """The doors of one plan, served in this process, fed by ``inbox``."""

    def __init__(self, plan: DoorsPlan, inbox: Inbox) -> None:
        self.plan, self.inbox = plan, inbox
        self.robot = RobotView(Path(plan.control), Path(plan.estop))
        self.base = Path(plan.state_dir)
        self.opened: dict[str, Any] = {}          # name -> the door serving
        self.errors: dict[str, str] = {}          # name -> why it is not served
        self.live: Any = None                     # Foxglove, which the channel feeds

    # -- opening -----------------------------------------------------------------------------------
    def open_all(self) -> None:
        for name, make in self._makers().items():
            self.open(name, make)

    def _makers(self) -> dict[str, Callable[[], Any]]:
        plan = self.plan
        makers: dict[str, Callable[[], Any]] = {}
        if plan.dashboard is not None:
            makers["dashboard"] = self._dashboard
        if plan.metrics is not None:
            makers["metrics"] = self._metrics
        if plan.foxglove is not None:
            makers["foxglove"] = self._foxglove
        return makers

    def open(self, name: str, make: Callable[[], Any]) -> None:
        try:
            door = make()
        except MaggieError as exc:
            self.errors[name] = str(exc)
            logger.warning(f"warning: {exc}; running without the {name}")
            return
        self.errors.pop(name, None)
        self.opened[name] = door
        if name == "foxglove":
            self.live = door
        logger.info(self._served_line(name, door.url))

    @staticmethod
    def _served_line(name: str, url: str) -> str:
        if name == "dashboard":
            return (f"dashboard at {url} (`maggie console dashboard-url` gives its address "
                    "with the operator's token)")
        if name == "metrics":
            return f"metrics at {url}metrics" if not url.startswith("unix:") \
                else f"metrics at {url} (GET /metrics)"
        return f"foxglove at {url} (Foxglove: open a connection, Foxglove WebSocket)"

    def _address(self, text: str) -> Address:
        return parse_address(text, self.base)

    def _dashboard(self) -> Any:
        from maggie_hw.service.doors.dashboard import Dashboard  # aiohttp, only when it is on
        assert self.plan.dashboard is not None and self.plan.tokens is not None
        door = Dashboard(self._address(self.plan.dashboard), Tokens(**self.plan.tokens), self.robot,
                         self.plan.about, self.plan.max_viewers, hosts=tuple(self.plan.hosts))
        door.start_serving()
        return door

    def _metrics(self) -> Any:
        from maggie_hw.service.doors.metrics import MetricsDoor, RobotCollector
        from maggie_hw.service.state.layout import JOURNAL
        assert self.plan.metrics is not None
        collector = RobotCollector(self.robot.status, self.robot.counters, self.base, self.base / JOURNAL,
                                   self.plan.state_max_bytes)
        tokens = None if self.plan.tokens is None else Tokens(**self.plan.tokens)
        door = MetricsDoor(self._address(self.plan.metrics), collector, tokens, hosts=tuple(self.plan.hosts))
        door.start_serving()
        return door

    def _foxglove(self) -> Any:
        from maggie_hw.service.doors.foxglove_live import FoxgloveLive
        assert self.plan.foxglove is not None
        live = FoxgloveLive(self._address(self.plan.foxglove), self.plan.about, self.plan.example)
        live.start()
        return live

    # -- living on the channel ---------------------------------------------------------------------
    def run(self) -> None:
        next_report = next_check = time.monotonic()
        while True:
            now = time.monotonic()
            if now >= next_report:
                self.report()
                next_report = now + REPORT_S
            if now >= next_check:
                self.check()
                next_check = now + CHECK_S
            try:
                message = self.inbox.get(max(0.0, min(next_report, next_check) - time.monotonic()))
            except EOFError:
                return
            if message is not None:
                self.take(*message)

    def take(self, kind: str, body: Any) -> None:
        """One message of the robot's, to the doors that show it."""
        live = self.live
        if kind == "status" and isinstance(body, dict):
            self.robot.update(body)
            if live is not None and isinstance(body.get("status"), dict):
                live.service(body["status"])
        elif live is None:
            return
        elif kind == "step" and isinstance(body, dict):
            live.step(body)
        elif kind == "mark" and isinstance(body, dict):
            live.mark(body)
        elif kind == "frames" and isinstance(body, list):
            for frame in body:
                with contextlib.suppress(KeyError, TypeError, ValueError):
                    live.frame(frame)

    def report(self) -> None:
        doors = {name: {"url": door.url, "listening": door.listening(), "error": None}
                 for name, door in self.opened.items()}
        doors.update({name: {"url": None, "listening": False, "error": why}
                      for name, why in self.errors.items()})
        self.inbox.report("report", {"doors": doors, "pid": os.getpid()})

    def check(self) -> None:
        """A door that stopped listening: said, and opened again in its place."""
        makers = self._makers()
        for name, door in list(self.opened.items()):
            if door.listening():
                continue
            logger.warning(f"{name} at {door.url} stopped listening; opened again")
            with contextlib.suppress(Exception):
                door.stop_serving() if hasattr(door, "stop_serving") else door.stop()
            del self.opened[name]
            self.open(name, makers[name])

    def close(self) -> None:
        for door in self.opened.values():
            with contextlib.suppress(Exception):
                door.stop_serving() if hasattr(door, "stop_serving") else door.stop()


def lower_weight() -> None:
    """The robot first: this process's CPU weight lowered (``nice``); said if it cannot be."""
    try:
        os.nice(NICE)
    except OSError as exc:
        logger.warning(f"the doors process runs at the robot's own CPU weight: nice refused ({exc.strerror})")


def foxglove_logs() -> None:
    """foxglove-sdk's own log (its server, in Rust) into Python's, and so through the rate
    limit, at warnings and above; set before its server starts, else it would set up a
    handler of its own."""
    try:
        import foxglove
    except ImportError:                     # Foxglove is an extra: without it, no such door
        return
    foxglove.set_log_level(logging.WARNING)


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="maggied-doors", description="maggied's doors process (started by "
                                "maggied: the dashboard, the metrics and Foxglove, apart from the robot)")
    p.add_argument("--channel", type=int, required=True, help="the robot's channel (an inherited descriptor)")
    args = p.parse_args(argv)
    # the robot ends it by closing the channel, once its own stop is done: a SIGTERM to the
    # whole unit (systemd's stop) or a Ctrl-C to the terminal's group is the robot's to act on
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    lower_weight()
    logs.setup("maggied")
    logging.getLogger().addHandler(OneLinePerKind())
    logging.getLogger().setLevel(logging.WARNING)
    foxglove_logs()
    inbox = Inbox(socket.socket(fileno=args.channel))
    try:
        first = inbox.get(60.0)
    except EOFError:
        return 0
    if first is None or first[0] != "plan" or not isinstance(first[1], dict):
        logger.warning("the doors process got no plan from the robot; it ends")
        return 2
    doors = Doors(DoorsPlan(**first[1]), inbox)
    try:
        doors.open_all()
        doors.run()
    finally:
        doors.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
