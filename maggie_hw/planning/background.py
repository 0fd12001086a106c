"""``model-based``'s planner for a robot that cannot wait: the same SimPlanner, in a process of its own.

On the fast simulator planning is synchronous: robot time stands still while the planner
works. On the robot it cannot: a plan takes seconds of CPU, and the control loop must go on
pumping the bus and feeding the watchdog. So the service's policy is given this planner:

    observe(record)     puts the skill in the outbox for the planning process
    plan(current)       returns ``current`` at once; the outbox goes to the planning process
                        with a request for a plan, unless a plan is already being made, in
                        which case it goes with the next request
    poll()              between two skills: the plan that was made, if one is ready (None
                        while planning, or when no estimate moved enough to plan again); a new
                        request starts if skills are waiting

The planning process keeps a :class:`~maggie_hw.planning.planner.SimPlanner` fed every
record once, so the plans are those the same experience would give on the simulator; which
record a plan was made from depends on how fast the planner is, which is why the robot's
service journals each plan it swaps in (the plan itself, a file) rather than the requests.

What the robot knows of the world is the planning process's estimator: each plan comes back
with its state, and ``state()`` is that state with the records observed since — what a
snapshot of the robot keeps, so that a restart (or a new planning process, when one dies
while planning or while idle: it is reported and replaced) starts from there and is handed
only those records, never the robot's whole life again.
"""

from __future__ import annotations

import math
import os
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from maggie_hw.decision.model_based import ModelBasedPolicy, Plan, empty_plan, load_plan
from maggie_hw.decision.observation import Experience, experience_entry, experience_from
from maggie_hw.errors import MaggieError
from maggie_hw.planning.estimates import Estimates
from maggie_hw.planning.estimator import Estimator
from maggie_hw.planning.planner import SimPlanner, planned_over
from maggie_hw.planning.worker import Job, Worker, WorkerDied
from maggie_hw.scenario.model import Scenario


@dataclass
class PlanReady:
    """A plan the planning process made, and what it was made from."""

    plan: Plan
    made_from: int                      # experience records
    seconds: float                      # of the planning process's time
    estimates: list[dict[str, Any]]     # each estimated number, for the operator (JSON-ready)


def estimates_summary(estimates: Estimates | None) -> list[dict[str, Any]]:
    """Each estimated number as the console shows it: prior, estimate, its interval, count."""
    if estimates is None:
        return []

    def clean(x: float | None) -> float | None:
        return None if x is None or not math.isfinite(x) else float(x)

    return [{"key": e.key, "unit": e.unit, "prior": clean(e.prior), "value": clean(e.value),
             "measured": clean(e.measured), "count": e.count,
             "ci95": None if e.ci is None else [clean(e.ci[0]), clean(e.ci[1])]}
            for e in estimates.items]


# -- in the planning process ------------------------------------------------------------------
_planner: SimPlanner | None = None


ORPHAN_CHECK_S = 1.0
MAX_DEATHS = 3          # planning processes dying one after another before the first plan: give up


def _start(prior: Scenario, seed: np.random.SeedSequence, parent: int) -> None:
    global _planner
    end_with_parent(parent)
    _planner = SimPlanner(prior, seed)


def end_with_parent(parent: int) -> None:
    """In a worker process: end it when the process that started it (``parent``, its pid as
    that process knew it — a parent killed while this one was still starting is gone before
    this runs) is gone: killed outright, nobody will ever ask it again, and work half done is
    worth nothing. Under systemd the cgroup goes anyway; a killed command line or test would
    leave it behind."""
    if os.getppid() != parent:
        os._exit(0)

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(ORPHAN_CHECK_S)
        os._exit(0)

    threading.Thread(target=watch, daemon=True, name="orphan-check").start()


Made = tuple["Plan | None", int, float, list[dict[str, Any]], dict[str, Any]]


def _plan(records: Sequence[Experience], current: Plan | None, known: dict[str, Any] | None = None) -> Made:
    """(the plan made, or None if no estimate moved; the records it was made from; CPU
    seconds; the estimates; the estimator's state after it). ``known``: with a new process's
    first request, what the robot knew (an estimator's state) — sent with the request, not
    with the process's start, whose arguments the robot would wait to hand over."""
    assert _planner is not None
    if known is not None:
        _planner.restore({"estimator": known, "after": []})
    start = time.process_time()
    for record in records:
        _planner.observe(record)
    plan = _planner.plan(current)
    seconds = time.process_time() - start
    return (None if plan is current else plan), _planner.estimator.records, seconds, \
        estimates_summary(_planner.estimates), _planner.estimator.state()


# -- in the robot's process -------------------------------------------------------------------
class BackgroundPlanner:
    """``decision.model_based.Planner`` whose planning runs in a separate process."""

    def __init__(self, prior: Scenario, seed: np.random.SeedSequence) -> None:
        self.prior, self.seed = prior, seed
        self.planned_objects, self.planned_actions = planned_over(prior)
        self._known = Estimator(prior).state()  # the planning process's estimator, last heard of
        self._after: list[Experience] = []      # the records observed since then
        self._outbox: list[Experience] = []     # ... and of those, the ones not yet sent
        self._pool: Worker | None = None
        self._job: Job | None = None
        self._current: Plan | None = None
        self._waiting = False                   # a plan was asked for while one was being made
        self.estimates: list[dict[str, Any]] = []
        self.failure: str | None = None     # why the last request failed, if it did
        self.deaths = 0                     # planning processes that died since the last plan

    @property
    def busy(self) -> bool:
        return self._job is not None

    def observe(self, record: Experience) -> None:
        self._after.append(record)
        self._outbox.append(record)

    def state(self) -> dict[str, Any]:
        """The planning process's estimator as it last said, and every record observed since."""
        return {"estimator": self._known, "after": [experience_entry(r) for r in self._after]}

    def restore(self, state: dict[str, Any]) -> None:
        """Know what ``state`` says (a service resuming its snapshot); a planning process that
        is already running is replaced by one that knows it too."""
        self._known = dict(state["estimator"])
        self._after = [experience_from(r) for r in state["after"]]
        self._outbox = list(self._after)
        if self._pool is not None:
            self._restart()

    def plan(self, previous: Plan | None) -> Plan:
        """Ask for a plan from everything observed; returns the plan in use (an empty one at first)."""
        self._current = previous if previous is not None and previous.index else None
        if previous is None or not self._job:
            self._submit()
        else:
            self._waiting = True
        return previous if previous is not None else empty_plan(len(self.planned_actions))

    def poll(self) -> PlanReady | None:
        """The plan made since the last poll, if one is ready; never waits."""
        job = self._job
        if job is None or not job.done():
            return None
        self._job = None
        try:
            plan, made_from, seconds, self.estimates, known = job.result()
            self.failure, self.deaths = None, 0
            del self._after[:made_from - self._known["records"]]     # the estimator has them now
            self._known = known
        except WorkerDied as exc:
            self.failure = f"the planning process died ({exc}); a new one is started"
            self.deaths += 1
            self._restart()
            self._submit()                  # the request again, to the new process
            return None
        except Exception as exc:  # the planner's own error: the robot goes on with its plan
            self.failure = f"planning failed: {exc}"
            return None
        if self._waiting:
            self._submit()
        return None if plan is None else PlanReady(plan, made_from, seconds, self.estimates)

    def first_plan(self, wait: Callable[[], None] = lambda: time.sleep(0.02),
                   stop: Callable[[], bool] = lambda: False) -> PlanReady | None:
        """The plan of the prior's numbers (and of what was observed), waited for with
        ``wait`` (a service pumps its bus and watchdog meanwhile): for a robot that has no plan
        yet. None if ``stop`` says so first."""
        self.plan(None)
        while not stop():
            ready = self.poll()
            if ready is not None:
                self.adopt(ready.plan)
                return ready
            if self.failure is not None and (not self.busy or self.deaths >= MAX_DEATHS):
                raise MaggieError(f"model-based: {self.failure}")
            wait()
        return None

    def adopt(self, plan: Plan) -> None:
        """The plan in use now (swapped in by the service): the next request plans against it."""
        self._current = plan if plan.index else None

    def _submit(self) -> None:
        """Hand the planning process the records it has not had and ask for a plan. A process
        that died while idle (killed, out of memory) is found here — its pool refuses the
        request — and replaced: the new one starts from the estimator's state last heard of,
        and is handed every record observed since."""
        self._waiting = False
        for _ in range(2):
            known = None
            if self._pool is None:
                self._pool = Worker(_start, (self.prior, self.seed, os.getpid()))
                self._outbox, known = list(self._after), self._known
            records, self._outbox = self._outbox, []
            try:
                self._job = self._pool.submit(_plan, records, self._current, known)
            except WorkerDied as exc:
                self.failure = f"the planning process died while idle ({exc}); a new one is started"
                self.deaths += 1
                self._restart()
                continue
            return
        self._job = None                    # tried again at the next request

    def _restart(self) -> None:
        self.close()                    # a new process starts from what was last heard of

    def close(self) -> None:
        """Stop planning now: a plan being made is dropped (the process is ended, not waited for)."""
        pool, self._pool, self._job = self._pool, None, None
        if pool is not None:
            pool.close()


class OnlinePlanning:
    """``model-based`` for a loop with no journal whose world does not wait (``maggie run`` on
    a scaled or real clock): each policy made by ``factory`` plans in a process of its own, and
    ``swap`` — called after every step, so between two skills — puts in the plans made."""

    def __init__(self, initial_tables: str | Path | None = None) -> None:
        self.initial_tables = initial_tables
        self.made: list[tuple[ModelBasedPolicy, BackgroundPlanner]] = []
        self.swaps = 0

    def factory(self, scenario: Scenario, seed: np.random.SeedSequence) -> ModelBasedPolicy:
        plan_seed, act_seed = seed.spawn(2)
        planner = BackgroundPlanner(scenario, plan_seed)
        if self.initial_tables is None:
            ready = planner.first_plan()
            assert ready is not None                    # nothing stops it
            plan = ready.plan
        else:
            plan = load_plan(scenario, planner.planned_actions, self.initial_tables)[0]
            planner.adopt(plan)
        policy = ModelBasedPolicy(scenario, planner, np.random.default_rng(act_seed), plan=plan)
        self.made.append((policy, planner))
        return policy

    def swap(self) -> None:
        for policy, planner in self.made:
            ready = planner.poll()
            if ready is not None:
                policy.plan = ready.plan
                planner.adopt(ready.plan)
                self.swaps += 1

    def close(self) -> None:
        for _, planner in self.made:
            planner.close()
