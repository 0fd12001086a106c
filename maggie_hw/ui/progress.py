"""Progress of long runs on stderr: a live bar on a terminal, sparse lines otherwise."""

from __future__ import annotations

import sys
import time
from types import TracebackType

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn


class RunProgress:
    def __init__(self, total: float, enabled: bool = True, label: str = "runs") -> None:
        self.total = total
        self.enabled = enabled
        self.label = label
        self.done: float = 0
        self._live = enabled and sys.stderr.isatty()
        self._next_line = 0.0
        self._progress: Progress | None = None

    def __enter__(self) -> RunProgress:
        if self._live:
            self._progress = Progress(TextColumn("{task.description}"), BarColumn(),
                                      MofNCompleteColumn(), TimeRemainingColumn(),
                                      console=Console(stderr=True), transient=True)
            self._progress.start()
            self._task = self._progress.add_task(self.label, total=self.total)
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
            print(f"[{self.done:,.0f}/{self.total:,.0f} {self.label}] {what}", file=sys.stderr, flush=True)
            self._next_line = now + 2.0

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        if self._progress is not None:
            self._progress.stop()
