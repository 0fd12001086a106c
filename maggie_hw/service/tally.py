"""What the decision loop counts for the service's metrics, this life of the service."""

from __future__ import annotations

import threading
from collections import Counter


class Tally:
    """What the loop counts for the metrics, this life: skills by action and outcome, plans
    swapped in and the planning time they took."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.skills: Counter[tuple[str, str]] = Counter()
        self.plan_swaps = 0
        self.planning_s = 0.0

    def skill(self, action: str, status: str) -> None:
        with self._lock:
            self.skills[(action, status)] += 1

    def plan(self, seconds: float) -> None:
        with self._lock:
            self.plan_swaps += 1
            self.planning_s += seconds

    def snapshot(self) -> tuple[dict[tuple[str, str], int], int, float]:
        with self._lock:
            return dict(self.skills), self.plan_swaps, self.planning_s
