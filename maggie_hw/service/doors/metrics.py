"""The robot's metrics for Prometheus: ``GET /metrics`` in the text exposition format.

A lab that runs several robots watches them as it watches any service: Prometheus scrapes
each one, Grafana draws them, alert rules page someone (``systemd/prometheus/``). The
figures are read, at each scrape, from what the robot last published to the doors process —
its status, the one ``maggie console status`` gets, and what its loop counts this life
(``Tally``); counters of a life start at 0, which Prometheus' ``rate()`` and ``increase()``
take in their stride (``maggie_robot_start_time_seconds`` says when it started). Before the
robot has published a status that holds its state (it is starting) a scrape is 503, never
a row of zeros; until every board has spoken this life, no level and no Wb (what the
status holds then is the scenario's initial numbers, not readings). A restart is no reset
of what the journal counts: ``maggie_updates_total`` and ``maggie_robot_seconds`` go on.
Exposition is prometheus-client's own.

    maggie_updates_total                 Q-updates (or model records) since the state began
    maggie_skills_total{action,status}   skills ended this life, by outcome
    maggie_wellbeing, maggie_secure      Wb now; 1 while in the secure area
    maggie_drive{drive}, maggie_level{level}
    maggie_board_ready{board}            1 while the board's heartbeats say operational
    maggie_hold{reason}                  1 while that keeps skills from starting
    maggie_estop                         1 while the e-stop is latched
    maggie_bus_reopens_total, maggie_dropped_frames_total{reason}
    maggie_plan_swaps_total, maggie_planning_seconds_total
    maggie_journal_bytes, maggie_state_bytes, maggie_state_max_bytes, maggie_robot_seconds
    maggie_state_fs_avail_bytes, maggie_state_fs_size_bytes   the state's filesystem (statvfs)

Served by a ``WebDoor`` of its own (its own 64 connections, a request head within 2 s, an
idle connection closed for a new one: a crowd cannot keep Prometheus out). On loopback (the
default) it is open to local users, as Prometheus endpoints and ``foxglove_bridge`` are; on
any other address, or a Unix socket a proxy fronts, a scrape needs the dashboard's viewer
(or operator) token as ``Authorization: Bearer`` — Prometheus' ``authorization``.
"""

from __future__ import annotations

import asyncio
import os
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from aiohttp import web
from prometheus_client import CollectorRegistry, ProcessCollector, generate_latest
from prometheus_client.core import CounterMetricFamily, GaugeMetricFamily, Metric
from prometheus_client.exposition import CONTENT_TYPE_LATEST

from maggie_hw.service.config import Address
from maggie_hw.service.core.counters import Tally
from maggie_hw.service.core.holds import HELD
from maggie_hw.service.doors.limits import Refusals
from maggie_hw.service.doors.tokens import Tokens, bearer
from maggie_hw.service.doors.web_door import RETRY_AFTER_S, WebDoor
from maggie_hw.service.state.retention import file_size, state_size

MAX_CONNECTIONS = 64            # scrapers are few
HEAD_TIMEOUT_S = 2.0            # a scraper asks at once
HOLDS = tuple(str(state) for state in HELD)

Status = Callable[[], "dict[str, Any] | None"]
Counters = Callable[[], "dict[str, Any]"]


class RobotCollector:
    """prometheus-client's custom collector: every figure from one status, at each scrape."""

    def __init__(self, status: Status, counters: Counters, state_dir: Path, journal: Path,
                 max_bytes: float = 500e6) -> None:
        self.status, self.counters, self.state_dir, self.journal = status, counters, state_dir, journal
        self.max_bytes = max_bytes

    def collect(self) -> Iterator[Metric]:
        st = self.status() or {}
        skills, swaps, planning_s, started = Tally.from_counters(self.counters())
        yield CounterMetricFamily("maggie_updates", "Q-updates (model records) since the state began",
                                  value=float(st.get("updates") or 0))
        by_outcome = CounterMetricFamily("maggie_skills", "skills ended this life, by outcome",
                                         labels=["action", "status"])
        for (action, status), n in sorted(skills.items()):
            by_outcome.add_metric([action, status], n)
        yield by_outcome
        yield GaugeMetricFamily("maggie_robot_seconds", "robot time, over the service's lives",
                                value=float(st.get("robot_s") or 0.0))
        wb, secure = st.get("wellbeing"), st.get("secure")
        # before every board has spoken this life, a level (and Wb, which it enters) is the
        # scenario's initial number, not a reading: no sample rather than one made up
        heard = bool(st.get("boards")) and "absent" not in st["boards"].values()
        if wb is not None and heard:
            yield GaugeMetricFamily("maggie_wellbeing", "Wb now (eq 13)", value=float(wb))
            if secure is not None:
                yield GaugeMetricFamily("maggie_secure", "1 while Wb is in the secure area",
                                        value=float(wb >= secure))
        yield _labelled("maggie_drive", "each drive now", "drive", st.get("drives") or {})
        yield _labelled("maggie_level", "each level as the robot reads it (the battery, %)", "level",
                        (st.get("levels") or {}) if heard else {})
        yield _labelled("maggie_board_ready", "1 while the board's heartbeats say operational", "board",
                        {b: float(h == "ready") for b, h in (st.get("boards") or {}).items()})
        yield _labelled("maggie_hold", "1 while this keeps skills from starting", "reason",
                        {h: float(st.get("state") == h) for h in HOLDS})
        yield GaugeMetricFamily("maggie_estop", "1 while the e-stop is latched",
                                value=float(bool(st.get("estop"))))
        if started:
            yield GaugeMetricFamily("maggie_robot_start_time_seconds", "when this life of the robot's "
                                    "service began (Unix time)", value=started)
        bus = st.get("bus") or {}
        yield CounterMetricFamily("maggie_bus_reopens", "times the bus was closed and opened again",
                                  value=float(bus.get("reopens") or 0))
        dropped = CounterMetricFamily("maggie_dropped_frames", "frames dropped, by reason", labels=["reason"])
        for reason, n in sorted((st.get("dropped_frames") or {}).items()):
            dropped.add_metric([reason], n)
        yield dropped
        yield CounterMetricFamily("maggie_plan_swaps", "plans swapped in this life (model-based)",
                                  value=float(swaps))
        yield CounterMetricFamily("maggie_planning_seconds", "wall time the plans swapped in took",
                                  value=planning_s)
        yield GaugeMetricFamily("maggie_journal_bytes", "the live journal segment's size",
                                value=float(file_size(self.journal)))
        yield GaugeMetricFamily("maggie_state_bytes", "the state directory's files (what retention bounds)",
                                value=float(state_size(self.state_dir)))
        yield GaugeMetricFamily("maggie_state_max_bytes", "the retention's bound on them (max_mb)",
                                value=float(self.max_bytes))
        try:
            fs = os.statvfs(self.state_dir)
        except OSError:
            return
        yield GaugeMetricFamily("maggie_state_fs_avail_bytes", "free space (for the service's user) "
                                "of the filesystem the state directory is on",
                                value=float(fs.f_bavail * fs.f_frsize))
        yield GaugeMetricFamily("maggie_state_fs_size_bytes", "size of the filesystem the state "
                                "directory is on", value=float(fs.f_blocks * fs.f_frsize))


def _labelled(name: str, doc: str, label: str, values: dict[str, Any]) -> GaugeMetricFamily:
    family = GaugeMetricFamily(name, doc, labels=[label])
    for key, value in values.items():
        family.add_metric([str(key)], float(value))
    return family


class MetricsDoor(WebDoor):
    """/metrics of one robot, on its own bounded door."""

    what = "metrics"
    head_timeout_s = HEAD_TIMEOUT_S

    def __init__(self, address: Address, collector: RobotCollector, tokens: Tokens | None,
                 hosts: tuple[str, ...] = (), refusals: Refusals | None = None) -> None:
        super().__init__(address, MAX_CONNECTIONS, hosts, refusals)
        self.collector = collector
        self.registry = CollectorRegistry()
        self.registry.register(collector)
        self.registry.register(ProcessCollector(registry=None))
        self.tokens = None if address.is_loopback else tokens
        self.scrapes = 0

    def add_routes(self, app: web.Application) -> None:
        app.router.add_get("/metrics", self._metrics)

    async def _metrics(self, request: web.Request) -> web.StreamResponse:
        given = bearer(request.headers.get("Authorization", ""))
        if self.tokens is not None and self.tokens.role(given) is None:
            self.refused += 1
            self.refusals.refuse("a scrape without the token")
            raise web.HTTPUnauthorized(text="off loopback, a scrape needs the dashboard's viewer "
                                                "token: Authorization: Bearer TOKEN\n")
        status = self.collector.status()
        if status is None or status.get("updates") is None:     # starting: its state not read yet
            raise web.HTTPServiceUnavailable(text="the robot has published no status yet: it is "
                                                  "starting\n", headers={"Retry-After": str(RETRY_AFTER_S)})
        # the state directory's sizes: off the door's loop
        body = await asyncio.get_running_loop().run_in_executor(None, generate_latest, self.registry)
        self.scrapes += 1
        return web.Response(body=body, headers={"Content-Type": CONTENT_TYPE_LATEST})
