"""What the service's doors may take of their process's file descriptors, and how they say
what they turn away.

A door that accepts whatever connects runs its process out of descriptors (4,200 half
requests on the dashboard left ``maggied`` unable to write a snapshot), so each door holds at
most its share of the descriptor limit (``LimitNOFILE`` in the unit; each process has its
own), the rest kept for the process's own files. In the robot process the one door a crowd
reaches is the control socket: it takes half of what the robot's own files, the bus and the
planning process leave. In the doors process, Foxglove's front takes two descriptors a
client (the client's and the server's behind it), the metrics their own 64, the dashboard the
rest. A refusal is a client's doing, never the service's: it is said on one line per kind,
at most once every ``REPEAT_S`` with the count since — a flood of bad requests cannot become
a flood of lines (journald would drop the service's own).
"""

from __future__ import annotations

import logging
import resource
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

from maggie_hw.logs import REPEAT_S, RateLimit

RESERVED_FDS = 128              # a process's own: journal, logs, bus, planning pipes, sockets
MIN_CLIENTS = 4
FOXGLOVE_MAX = 256              # Foxglove clients at most (a handful is a lab's use)
METRICS_MAX = 64                # scrapers (the metrics' own door)
logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class Budget:
    """Connections each door may hold at once, out of ``limit`` descriptors of its process:
    the control socket's of the robot's, the others of the doors process's."""

    limit: int
    control: int
    dashboard: int
    foxglove: int


def descriptor_limit() -> int:
    soft, _ = resource.getrlimit(resource.RLIMIT_NOFILE)
    return 65536 if soft == resource.RLIM_INFINITY else int(soft)


def budget(limit: int | None = None) -> Budget:
    """The doors' shares of ``limit`` descriptors (the process's soft limit by default): at
    4096 (the shipped unit's), 1984 control clients in the robot process; 256 Foxglove clients
    and 3391 dashboard connections in the doors process."""
    limit = descriptor_limit() if limit is None else limit
    free = limit - min(RESERVED_FDS, limit // 2)
    foxglove = max(MIN_CLIENTS, min(FOXGLOVE_MAX, free // 8))
    return Budget(limit, control=max(MIN_CLIENTS, free // 2), foxglove=foxglove,
                  dashboard=max(MIN_CLIENTS, free - 2 * foxglove - min(METRICS_MAX, free // 8) - 1))


class Refusals:
    """Counts what a door turned away, by kind, and says it (its door's logger, a warning):
    the first time, then at most once every ``repeat_s`` with how many there were since
    (:class:`maggie_hw.logs.RateLimit`)."""

    def __init__(self, door: str, repeat_s: float = REPEAT_S,
                 now: Callable[[], float] = time.monotonic,
                 write: Callable[[str], None] | None = None, verb: str = "refused") -> None:
        self.door = door
        self.verb = f"{verb} " if verb else ""
        self.limit = RateLimit(repeat_s, now)
        self.write = write or logger.warning
        self.counts: dict[str, int] = {}
        self._lock = threading.Lock()

    def refuse(self, kind: str, detail: str = "") -> None:
        with self._lock:
            self.counts[kind] = self.counts.get(kind, 0) + 1
        more = self.limit.admit(kind)
        if more is not None:
            self.write(f"{self.door}: {self.verb}{kind}{': ' + detail if detail else ''}"
                       f"{self.limit.since(more)}")

    def total(self) -> int:
        with self._lock:
            return sum(self.counts.values())


class RefusalFilter(logging.Filter):
    """aiohttp and asyncio log a client's bad request or a vanished peer with a traceback
    (11 lines for a malformed request, 24 for a closed event stream): each record of a
    client's doing (``kinds``: a text in it → the kind of refusal) becomes one counted
    refusal, and nothing else of it is written. Any other record is the service's own fault
    and goes through whole."""

    def __init__(self, refusals: Refusals, kinds: dict[str, str]) -> None:
        super().__init__()
        self.refusals, self.kinds = refusals, kinds

    def filter(self, record: logging.LogRecord) -> bool:
        exc = record.exc_info[1] if record.exc_info else None
        text = f"{record.getMessage()} {type(exc).__name__ if exc else ''} {exc or ''}"
        for needle, kind in self.kinds.items():
            if needle in text:
                self.refusals.refuse(kind, _first_line(str(exc) if exc else record.getMessage()))
                return False
        return True                     # the service's own fault: said whole


def _first_line(text: str, width: int = 120) -> str:
    line = text.strip().splitlines()[0] if text.strip() else ""
    return line if len(line) <= width else line[:width - 1] + "…"
