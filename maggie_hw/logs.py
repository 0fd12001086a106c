"""One way to log, for every program of the package: a logger per module, set up once by the
program that runs (``maggied``, its doors process, the ``maggie`` command).

Library code never prints: it logs to ``logging.getLogger(__name__)``, and the program's
:func:`setup` writes each record as a line per line of its message. Information goes to
stdout and problems (warnings and errors) to stderr, each line named by the program::

    maggied: ready
    maggied: warning: the journal's segment 3 is not closed: ...

Under systemd, whose journal already names the program, a stream connected to the journal
(``JOURNAL_STREAM``, systemd.exec(5)) gets each line prefixed with its priority instead —
``<3>`` an error, ``<4>`` a warning, ``<6>`` information (sd-daemon(3)) — so
``journalctl -p warning -u maggied`` shows the problems and nothing else.

:class:`RateLimit` is the one bound on how often a kind of line is said, for every door's
refusals and the libraries' own logs in the doors process (``service.doors.limits``): the
first of a kind at once, then at most one every ``repeat_s`` with how many there were since.
A crowd at a door is said in a few lines a minute, never a line per client.
"""

from __future__ import annotations

import logging
import os
import sys
import threading
import time
from collections.abc import Callable
from typing import IO

PRIORITY = {logging.CRITICAL: 2, logging.ERROR: 3, logging.WARNING: 4, logging.INFO: 6, logging.DEBUG: 7}
ROOT = "maggie_hw"
REPEAT_S = 60.0


def priority(level: int) -> int:
    """The journal's priority of a logging level (a level between two takes the lower's)."""
    return next((p for lv, p in sorted(PRIORITY.items(), reverse=True) if level >= lv), 7)


def to_journal(stream: IO[str]) -> bool:
    """Whether ``stream`` is the one systemd connected to its journal (``JOURNAL_STREAM`` is
    its device and inode: a stream redirected elsewhere by the program is not)."""
    said = os.environ.get("JOURNAL_STREAM", "")
    try:
        device, inode = (int(part) for part in said.split(":"))
        st = os.fstat(stream.fileno())
    except (ValueError, OSError, AttributeError):
        return False
    return (st.st_dev, st.st_ino) == (device, inode)


class LineFormatter(logging.Formatter):
    """A record as lines: each named by the program, or prefixed with its journal priority."""

    def __init__(self, program: str, journal: bool) -> None:
        super().__init__()
        self.program, self.journal = program, journal

    def format(self, record: logging.LogRecord) -> str:
        text = record.getMessage()
        if record.exc_info:
            text += "\n" + self.formatException(record.exc_info)
        program = getattr(record, "program", self.program)      # a line may name it more fully
        prefix = f"<{priority(record.levelno)}>" if self.journal else f"{program}: "
        return "\n".join(prefix + line for line in text.splitlines() or [""])


class _ProgramStream(logging.StreamHandler):
    """A handler on the program's stdout or stderr as it is when a record comes (a test's
    capture, a redirection made after the setup), or on a stream given once."""

    def __init__(self, which: str, given: IO[str] | None) -> None:
        super().__init__(given or getattr(sys, which))
        self.which, self.given = which, given

    def emit(self, record: logging.LogRecord) -> None:
        if self.given is None:
            self.stream = getattr(sys, self.which)
        super().emit(record)


class _Below(logging.Filter):
    def __init__(self, level: int) -> None:
        super().__init__()
        self.level = level

    def filter(self, record: logging.LogRecord) -> bool:
        return record.levelno < self.level


def setup(program: str, info: IO[str] | None = None, problems: IO[str] | None = None,
          level: int = logging.INFO, logger: str = ROOT) -> logging.Logger:
    """Send ``logger``'s records (the package's, by default) to the program's streams: below
    WARNING to ``info`` (stdout), the rest to ``problems`` (stderr). Called again, it replaces
    what it set before (a test, or a program that runs another's ``main``)."""
    target = logging.getLogger(logger)
    for old in [h for h in target.handlers if isinstance(h, _ProgramStream)]:
        target.removeHandler(old)
    for which, stream, threshold, below in (("stdout", info, logging.DEBUG, logging.WARNING),
                                            ("stderr", problems, logging.WARNING, None)):
        handler = _ProgramStream(which, stream)
        handler.setLevel(threshold)
        if below is not None:
            handler.addFilter(_Below(below))
        handler.setFormatter(LineFormatter(program, to_journal(handler.stream)))
        target.addHandler(handler)
    target.setLevel(level)
    target.propagate = logger != ROOT
    return target


class RateLimit:
    """How often each kind of line is said: the first at once, then at most once every
    ``repeat_s`` (on ``now``'s clock) with the count of those left unsaid since. Thread-safe:
    every door's threads share their door's."""

    def __init__(self, repeat_s: float = REPEAT_S, now: Callable[[], float] = time.monotonic) -> None:
        self.repeat_s, self.now = repeat_s, now
        self._said_at: dict[str, float] = {}
        self._unsaid: dict[str, int] = {}
        self._lock = threading.Lock()

    def admit(self, kind: str) -> int | None:
        """None if a line of ``kind`` is not to be said now; else how many went unsaid before it."""
        with self._lock:
            t = self.now()
            last = self._said_at.get(kind)
            if last is not None and t - last < self.repeat_s:
                self._unsaid[kind] = self._unsaid.get(kind, 0) + 1
                return None
            self._said_at[kind] = t
            return self._unsaid.pop(kind, 0)

    def since(self, more: int) -> str:
        """The words a line carries for those left unsaid before it."""
        return f" (and {more} more in the last {self.repeat_s:.0f} s)" if more else ""
