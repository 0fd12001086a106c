"""The operator's acts on the robot: the e-stop and its release, pause and resume, a switch of
phase.

They come from any socket's thread — the e-stop's datagram, the control socket, the dashboard
by either — before the robot is up as after. The e-stop halts the base at once (where the
robot can reach it), then latches on disk (``estop_latch``), and only then is it answered;
a release is on disk before the robot is let go. Each act is queued for the decision log,
which the loop alone writes (``write_to``), with who asked and the robot time it was taken at.
"""

from __future__ import annotations

import threading
from collections import deque
from collections.abc import Callable
from pathlib import Path
from typing import Any, Protocol

from maggie_hw.errors import MaggieError
from maggie_hw.service.state.estop_latch import EstopLatch

Act = tuple[str, str, "float | None"]          # (act, who asked, robot time — None: not yet known)


class ActLog(Protocol):
    def record_act(self, act: str, by: str, robot_s: float | None) -> None: ...


class OperatorActs:
    """The e-stop (``estop``: the latch in memory, which the robot's loop reads) and the pause
    of one service, and the acts not yet in its decision log."""

    def __init__(self, state_dir: Path, say: Callable[[str], None]) -> None:
        self.latch = EstopLatch(state_dir)
        self.estop = threading.Event()
        self.paused = threading.Event()
        self.say = say
        self._lock = threading.Lock()
        self.pending: deque[Act] = deque(maxlen=256)

    def read_latch(self) -> None:
        """The latch as the last life left it, said first: a latched service starts held."""
        engaged = self.latch.load()
        if self.latch.problem:
            self.say(self.latch.problem)
        if engaged is not None:
            self.estop.set()
            self.say(f"{engaged.said()}: held, the base stopped, no skill starts until an operator "
                     "releases it (maggie console release)")

    def engage(self, by: str, robot_s: float | None, halt: Callable[[], None] | None) -> dict[str, Any]:
        """The e-stop: ``halt`` (the base, at once), the latch on disk, then the answer's extra
        fields (whether it is durable)."""
        with self._lock:
            self.estop.set()
            if halt is not None:
                halt()
            problem = self.latch.engage(by, robot_s)
        if problem:
            self.say(problem)
        self.pending.append(("estop", by, robot_s))
        return {"durable": problem is None, **({"warning": problem} if problem else {})}

    def release(self, by: str, robot_s: float | None) -> None:
        """An operator's release: on disk, then the robot free (StateWriteError: not released)."""
        with self._lock:
            self.latch.release(by)
            self.estop.clear()
        self.pending.append(("release", by, robot_s))

    def pause(self, by: str, on: bool, robot_s: float | None) -> None:
        (self.paused.set if on else self.paused.clear)()
        self.pending.append(("pause" if on else "resume", by, robot_s))

    def switched(self, phase: str, by: str, robot_s: float | None) -> None:
        """An operator's switch of phase (the loop has made it): for the log, as ``phase NAME``."""
        self.pending.append((f"phase {phase}", by, robot_s))

    def status(self) -> dict[str, Any]:
        engaged = self.latch.engaged
        return {"estop": self.estop.is_set(), "paused": self.paused.is_set(),
                "estop_since": None if engaged is None else {**engaged.as_status(),
                                                             "durable": self.latch.durable}}

    def write_to(self, log: ActLog, robot_now: float | None) -> None:
        """The acts not yet in the decision log, written (by the loop's thread); one taken
        before robot time was known is at ``robot_now``. A full disk: tried again next time."""
        while self.pending:
            act, by, robot_s = self.pending[0]
            try:
                log.record_act(act, by, robot_now if robot_s is None else robot_s)
            except MaggieError:
                return
            self.pending.popleft()
