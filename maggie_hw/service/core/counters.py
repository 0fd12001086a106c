"""What the decision loop counts for the service's metrics, this life of the service."""

from __future__ import annotations

import threading
import time
from collections import Counter
from typing import Any


class Tally:
    """What the loop counts for the metrics, this life: skills by action and outcome, plans
    swapped in and the planning time they took."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.skills: Counter[tuple[str, str]] = Counter()
        self.plan_swaps = 0
        self.planning_s = 0.0
        self.started = time.time()                  # when this life began (Unix time)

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

    def counters(self) -> dict[str, Any]:
        """As the robot publishes them to the doors process (JSON)."""
        skills, swaps, planning_s = self.snapshot()
        return {"skills": [[a, s, n] for (a, s), n in sorted(skills.items())], "plan_swaps": swaps,
                "planning_s": planning_s, "started": self.started}

    @staticmethod
    def from_counters(c: dict[str, Any]) -> tuple[dict[tuple[str, str], int], int, float, float]:
        """(skills, plan swaps, planning seconds, start) from ``counters``' JSON."""
        skills = {(str(a), str(s)): int(n) for a, s, n in c.get("skills") or []}
        return (skills, int(c.get("plan_swaps") or 0), float(c.get("planning_s") or 0.0),
                float(c.get("started") or 0.0))
