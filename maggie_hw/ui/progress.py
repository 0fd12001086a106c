"""Progress of long runs on stderr: a live bar on a terminal, sparse lines otherwise."""

from __future__ import annotations

import sys
import time
from types import TracebackType

from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    ProgressColumn,
    Task,
    TextColumn,
    TimeRemainingColumn,
)
from rich.text import Text


class _RateColumn(ProgressColumn):
    """Units per second, of what was done since the bar started (a resumed part excluded)."""

    def __init__(self, label: str) -> None:
        super().__init__()
        self.label = label

    def render(self, task: Task) -> Text:
        speed = task.finished_speed or task.speed
        return Text("" if speed is None else f"{speed:,.1f} {self.label}/s", style="progress.data.speed")


class RunProgress:
    """``total`` units of work, ``done`` of them already (a resumed sweep's); with ``rate``, the
    units per second are shown beside the time left."""

    def __init__(self, total: float, enabled: bool = True, label: str = "runs", done: float = 0,
                 rate: bool = False) -> None:
        self.total = total
        self.enabled = enabled
        self.label = label
        self.done: float = done
        self.rate = rate
        self._live = enabled and sys.stderr.isatty()
        self._next_line = 0.0
        self._start = time.monotonic()
        self._started_at = done
        self._progress: Progress | None = None

    def __enter__(self) -> RunProgress:
        self._start = time.monotonic()
        if self._live:
            columns: list[ProgressColumn | str] = [TextColumn("{task.description}"), BarColumn(),
                                                   MofNCompleteColumn()]
            if self.rate:
                columns.append(_RateColumn(self.label))
            columns.append(TimeRemainingColumn())
            self._progress = Progress(*columns, console=Console(stderr=True), transient=True)
            self._progress.start()
            self._task = self._progress.add_task(self.label, total=self.total, completed=int(self.done))
        return self

    def advance(self, what: str, amount: float = 1) -> None:
        # a phase ends at the first decision after its end: the last step may overrun the total
        step = min(amount, self.total - self.done)
        self.done += step
        if not self.enabled:
            return
        if self._progress is not None:
            self._progress.update(self._task, advance=step, description=what)
            return
        now = time.monotonic()
        last = self.done >= self.total
        if now >= self._next_line or (last and step > 0):
            print(f"[{self.done:,.0f}/{self.total:,.0f} {self.label}{self._rate_text(now)}] {what}",
                  file=sys.stderr, flush=True)
            self._next_line = now + 2.0

    def note(self, text: str) -> None:
        """A line of its own above the bar (or among the progress lines)."""
        if not self.enabled:
            return
        if self._progress is not None:
            self._progress.console.print(text, highlight=False, markup=False)
        else:
            print(text, file=sys.stderr, flush=True)

    def _rate_text(self, now: float) -> str:
        if not self.rate or now <= self._start or self.done <= self._started_at:
            return ""
        speed = (self.done - self._started_at) / (now - self._start)
        left = (self.total - self.done) / speed
        return f", {speed:,.1f} {self.label}/s, {_duration(left)} left"

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        if self._progress is not None:
            self._progress.stop()


def _duration(seconds: float) -> str:
    s = int(round(seconds))
    return f"{s // 3600}:{s // 60 % 60:02d}:{s % 60:02d}"
