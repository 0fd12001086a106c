"""The step's row and its update on their way to disk, kept while they cannot be written.

The row goes before the update: a crash between them leaves a row to mark, never a durable
update without its row. A write that fails (a full disk, a read-only state directory) keeps
both and holds the service — no skill starts — until a try every ``RETRY_WALL_S`` succeeds.
"""

from __future__ import annotations

import logging
import time
from typing import Any

from maggie_hw.decision.agent import LearningUpdate
from maggie_hw.errors import StateWriteError
from maggie_hw.service.state.decision_log import DecisionLog
from maggie_hw.service.state.learning_store import LearningStore

logger = logging.getLogger(__name__)

RETRY_WALL_S = 1.0           # between tries of a state write that failed


class PendingWrites:
    """What waits to be written, and the error that keeps it waiting."""

    def __init__(self, store: LearningStore, log: DecisionLog) -> None:
        self.store, self.log = store, log
        self.rows: list[dict[str, Any]] = []
        self.update: tuple[LearningUpdate, str, float, float] | None = None
        self.error: StateWriteError | None = None
        self._failed_at = 0.0
        self._next_try = 0.0

    def add(self, row: dict[str, Any], update: tuple[LearningUpdate, str, float, float] | None) -> None:
        """One step's row and, if it was learned from, its update (with phase and times)."""
        self.rows.append(row)
        if update is not None:
            self.update = update

    def write(self) -> bool:
        """Write what waits; on failure keep it (True: all written)."""
        try:
            while self.rows:
                self.log.record(self.rows[0])
                self.rows.pop(0)
            update, self.update = self.update, None
            if update is not None:
                # if this fails, the store keeps it pending
                self.store.append(*update, step=self.log.next_id - 1)
            else:
                self.store.retry()
        except StateWriteError as exc:
            if self.error is None:
                self._failed_at = time.monotonic()
                logger.warning(f"{'disk full' if exc.disk_full else 'cannot write'}: {exc}; holding: no "
                               f"skill starts until it is written (tried every {RETRY_WALL_S:g} s)")
            self.error = exc
            return False
        if self.error is not None:
            logger.warning(f"the state is written again after {time.monotonic() - self._failed_at:.0f} s; "
                           "resuming")
            self.error = None
        return True

    def try_again(self) -> None:
        """While held: a try when one is due."""
        if self.error is None:
            return
        now = time.monotonic()
        if now >= self._next_try and not self.write():
            self._next_try = now + RETRY_WALL_S

    def finish(self) -> None:
        """At the stop: the last snapshot, unless an update could not be written."""
        store = self.store
        if store.pending is not None:
            logger.warning(f"update {store.progress.updates} could not be written ({self.error}); "
                           f"a restart resumes with the {store.progress.updates} updates on disk")
            return
        store.try_snapshot()
