"""The robot's side of the doors process: started, fed, heard and watched by the robot's loop.

A crowd at the dashboard's port, at Foxglove's or at /metrics cost the robot its boards when
they were served in its own process: their work delayed the CAN listener and the loop, and
their connections took the descriptors the robot's files needed. So every door a crowd can
reach runs in a process of its own (``doors.process``), at a lower CPU weight, with its own
descriptors; the robot starts it, hands it its plan (``DoorsPlan``, through the channel:
nothing on its command line), feeds it through ``channel.Feed`` — status, steps, plans,
frames, all of it dropped and counted rather than waited for — and reads what it says of its
doors without waiting. A doors process that ends, or that stops reading its channel for
``STUCK_S``, is said once and started again (after a pause that grows while it keeps
dying); the robot goes on deciding whatever it does.

``FrameFeed`` is the listener of the robot's Notifier (and of the frames it sends) that
gathers the frames Foxglove shows; the loop hands them on in batches.
"""

from __future__ import annotations

import contextlib
import dataclasses
import subprocess
import sys
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import can

from maggie_hw.assembly.mcap_log import frame_message
from maggie_hw.assembly.robot_timed import RobotTimed
from maggie_hw.scenario.model import Scenario
from maggie_hw.service.config import ServiceConfig
from maggie_hw.service.doors.channel import Feed, channel_pair
from maggie_hw.service.doors.estop import estop_socket_path
from maggie_hw.service.doors.limits import Refusals
from maggie_hw.service.doors.tokens import Tokens

STUCK_S = 15.0                  # wall seconds of a full channel before the doors are started again
FIRST_PAUSE_S = 1.0             # before starting a doors process that died young, then doubled
MAX_PAUSE_S = 30.0
YOUNG_S = 10.0                  # a process that dies younger than this did not get going
REPORT_WAIT_S = 5.0             # a command that needs the doors' word waits this long for it
DOORS_COMMAND = (sys.executable, "-m", "maggie_hw.service.doors.process")
FRAMES_KEPT = 4096              # frames gathered between two looks of the loop, at most
FRAMES_PER_MESSAGE = 256


@dataclass
class DoorsPlan:
    """What the doors process is told when it starts: where each door listens, what it
    serves, and how it reaches the robot (the control socket, the e-stop's datagram)."""

    control: str
    estop: str
    state_dir: str
    about: dict[str, Any]
    state_max_bytes: float = 500e6          # the retention's bound (max_mb)
    dashboard: str | None = None
    max_viewers: int = 32
    hosts: list[str] = field(default_factory=list)
    metrics: str | None = None
    foxglove: str | None = None
    tokens: dict[str, str] | None = None
    example: dict[str, Any] = field(default_factory=dict)   # a row's shape: the channels' schemas

    @property
    def any_door(self) -> bool:
        return any((self.dashboard, self.metrics, self.foxglove))


def doors_plan(cfg: ServiceConfig, prior: Scenario, policy: str, tokens: Tokens | None) -> DoorsPlan:
    """The plan of the doors ``cfg`` opens, for a robot of ``prior`` run by ``policy``."""
    s = prior
    named = {"drives": {d.name: 0.0 for d in s.drives}, "motivations": dict.fromkeys(s.motivations, 0.0),
             "levels": {lv.name: 0.0 for lv in s.levels}, "states": {o.name: "" for o in s.objects}}
    return DoorsPlan(
        control=str(cfg.socket), estop=str(estop_socket_path(cfg.socket)), state_dir=str(cfg.state_dir),
        state_max_bytes=cfg.retention.max_mb * 1e6,
        about={"scenario": s.name, "policy": policy, "secure": s.secure, "ideal": s.wellbeing_ideal,
               "saturation": {d.name: d.saturation for d in s.drives}},
        dashboard=None if cfg.dashboard is None else str(cfg.dashboard), max_viewers=cfg.max_viewers,
        hosts=list(cfg.dashboard_hosts), metrics=None if cfg.metrics is None else str(cfg.metrics),
        foxglove=None if cfg.foxglove is None else str(cfg.foxglove),
        tokens=None if tokens is None else {"operator": tokens.operator, "viewer": tokens.viewer},
        example={**named, **{f"{k}_after": v for k, v in named.items() if k != "motivations"}})


class DoorsProcess:
    """The doors process of a robot: ``start``, then ``publish`` and ``poll`` from the loop."""

    def __init__(self, plan: DoorsPlan, write: Callable[[str], None] | None = None,
                 now: Callable[[], float] = time.monotonic, command: Sequence[str] = DOORS_COMMAND) -> None:
        self.plan = plan
        self.now, self.command = now, list(command)
        # what befalls it, a line per kind at most once a minute (a crash loop is one line)
        self.lines = Refusals("doors process", verb="", write=write, now=now)
        self.proc: subprocess.Popen[bytes] | None = None
        self.feed: Feed | None = None
        self.report: dict[str, Any] = {}        # what the doors process last said of its doors
        self.reported = threading.Event()      # ... it has said it once since its start
        self.restarts = 0
        self.dropped: dict[str, int] = {}      # messages dropped over every doors process
        self._started_at = 0.0
        self._pause_s = 0.0
        self._again_at: float | None = None    # when to start it again (it ended)
        self._closed_at: float | None = None   # when its end of the channel was found closed
        self._lock = threading.Lock()
        # the frames of the robot's bus that Foxglove shows, gathered for the loop to hand on
        self.frames = FrameFeed() if plan.foxglove is not None else None

    # -- its life --------------------------------------------------------------------------------
    def start(self) -> None:
        robot_end, doors_end = channel_pair()
        try:
            self.proc = subprocess.Popen([*self.command, "--channel", str(doors_end.fileno())],
                                         pass_fds=(doors_end.fileno(),), stdin=subprocess.DEVNULL)
        except OSError as exc:
            robot_end.close()
            self.lines.refuse("cannot start", f"{exc}; the robot runs without its doors")
            self._again_at = self.now() + MAX_PAUSE_S
            return
        finally:
            doors_end.close()
        self.feed = Feed(robot_end, self.now)
        self._started_at = self.now()
        self.reported.clear()
        self.feed.send("plan", dataclasses.asdict(self.plan))

    def stop(self) -> None:
        """At the service's stop: its channel closed (it ends on that), then waited for."""
        self._close_feed()
        proc, self.proc = self.proc, None
        if proc is not None:
            try:
                proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout=5)

    def _close_feed(self) -> None:
        if self.feed is not None:
            for kind, n in self.feed.dropped.items():
                self.dropped[kind] = self.dropped.get(kind, 0) + n
            self.feed.close()
            self.feed = None

    # -- the loop's side -------------------------------------------------------------------------
    def publish(self, kind: str, body: Any) -> None:
        if self.feed is not None:
            self.feed.send(kind, body)

    def poll(self) -> None:
        """Between two pumps: what the doors process said, whether it lives and reads."""
        now = self.now()
        if self.proc is None:
            if self._again_at is not None and now >= self._again_at:
                self._again_at = None
                self.start()
            return
        feed = self.feed
        if feed is not None:
            for kind, body in feed.reports():
                if kind == "report" and isinstance(body, dict):
                    with self._lock:
                        self.report = body
                    self.reported.set()
        code = self.proc.poll()
        why = f"exit {code}"
        if code is None and feed is not None and feed.behind_since is not None \
                and now - feed.behind_since > STUCK_S:
            self.proc.kill()
            code = self.proc.wait()
            why = f"it read nothing of its channel for {STUCK_S:.0f} s, and was killed"
        elif code is None and feed is not None and feed.closed:
            # its end closed: it is ending (the next look has its exit status), or, still there
            # STUCK_S later, lost
            self._closed_at = now if self._closed_at is None else self._closed_at
            if now - self._closed_at > STUCK_S:
                self.proc.kill()
                code = self.proc.wait()
                why = f"its end of the channel closed {STUCK_S:.0f} s ago, and it was killed"
        if code is None:
            return
        young = now - self._started_at < YOUNG_S
        self._pause_s = min(MAX_PAUSE_S, max(FIRST_PAUSE_S, 2 * self._pause_s)) if young else 0.0
        self.lines.refuse("ended", f"{why}; started again" + (f" in {self._pause_s:.0f} s" if self._pause_s
                                                                else "") + "; the robot went on deciding")
        self._close_feed()
        self.proc = None
        self._closed_at = None
        self.restarts += 1
        with self._lock:
            self.report = {}
        self._again_at = now + self._pause_s

    def hand_frames(self, said_up_to: Callable[[float], None]) -> None:
        """The frames gathered since the last look, in batches; ``said_up_to`` is told the
        robot time of the last of them before they go (``robot_time``: nothing is said past
        the mark)."""
        if self.frames is None:
            return
        for batch in self.frames.take():
            last = max((f["robot_s"] for f in batch if f["robot_s"] is not None), default=None)
            if last is not None:
                said_up_to(last)
            self.publish("frames", batch)

    # -- what the service asks of it ---------------------------------------------------------------
    @staticmethod
    def said(doors: DoorsProcess | None) -> dict[str, Any]:
        """The status's ``doors``: where each door listens now (None: off, not listening, or
        it could not be), and the doors process's own state."""
        listening = {} if doors is None else doors.doors()
        out: dict[str, Any] = {name: (listening.get(name) or {}).get("url")
                               if (listening.get(name) or {}).get("listening") else None
                               for name in ("dashboard", "metrics", "foxglove")}
        if doors is not None:
            out["process"] = doors.status()
        return out

    def doors(self) -> dict[str, Any]:
        """Each door as the doors process last said (``{"url", "listening", "error"}``)."""
        with self._lock:
            return dict(self.report.get("doors") or {})

    def door(self, name: str, wait: bool = False) -> dict[str, Any] | None:
        """One door's word (after waiting up to ``REPORT_WAIT_S`` for the process's first
        report, with ``wait``: a command asked right after the start); None if unsaid."""
        if wait and self.proc is not None:
            self.reported.wait(REPORT_WAIT_S)
        return self.doors().get(name)

    def status(self) -> dict[str, Any]:
        dropped = dict(self.dropped)
        if self.feed is not None:
            for kind, n in self.feed.dropped.items():
                dropped[kind] = dropped.get(kind, 0) + n
        return {"running": self.proc is not None and self.proc.poll() is None,
                "pid": None if self.proc is None else self.proc.pid,
                "restarts": self.restarts, "dropped": dropped}


class FrameFeed(RobotTimed):
    """The frames on the robot's bus, both ways, gathered for Foxglove's /can channels (a
    ``GuardedLog``'s logger); ``take`` hands them on in batches, the oldest dropped and
    counted when the loop falls behind."""

    def __init__(self) -> None:
        self._frames: deque[dict[str, Any]] = deque()
        self._lock = threading.Lock()
        self.dropped = 0

    def log(self, msg: can.Message, robot_s: float | None) -> None:
        frame = frame_message(msg, robot_s)
        with self._lock:
            if len(self._frames) >= FRAMES_KEPT:
                self._frames.popleft()
                self.dropped += 1
            self._frames.append(frame)

    def take(self) -> list[list[dict[str, Any]]]:
        """Every frame gathered since the last take, in batches of at most FRAMES_PER_MESSAGE."""
        with self._lock:
            frames, self._frames = list(self._frames), deque()
        return [frames[i:i + FRAMES_PER_MESSAGE] for i in range(0, len(frames), FRAMES_PER_MESSAGE)]

    def stop(self) -> None:
        with contextlib.suppress(Exception):
            self._frames.clear()
