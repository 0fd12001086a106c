"""Many protocol runs on the fast simulator, by policy name, on all the cores asked for.

``run_all`` is ``loop.compare.run_many`` for every policy (``model-based`` included), the
runs spread over ``jobs`` processes; the results are the same, run for run, whatever the
number of processes (each run is seeded by its own seed alone). ``learning_curve`` is the
exploit phase's figures against the hours explored before it.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from typing import Any

from maggie_hw.loop.compare import summarise
from maggie_hw.loop.protocol import RunResult
from maggie_hw.planning.policies import simulate
from maggie_hw.scenario.model import Scenario
from maggie_hw.scenario.structure import check_same_structure

Progress = Callable[[str, int], None]
# world, prior, policy, seed, hours, initial tables
Task = tuple[Scenario, Scenario | None, str, int, dict[str, float] | None, str | None]


def _run(task: Task) -> RunResult:
    scenario, prior, policy, seed, hours, initial = task
    result = simulate(scenario, policy, seed, hours=hours, prior=prior, initial_tables=initial)
    result.agent = None                      # the tables stay in the worker: only figures travel
    return result


def default_jobs() -> int:
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)


def run_tasks(tasks: Sequence[Task], jobs: int,
              progress: Callable[[Task], None] | None = None) -> list[RunResult]:
    """Every task, in order; with ``jobs`` > 1 in that many processes."""
    if jobs <= 1 or len(tasks) <= 1:
        out = []
        for t in tasks:
            out.append(_run(t))
            if progress is not None:
                progress(t)
        return out
    with ProcessPoolExecutor(max_workers=jobs) as pool:
        results: list[RunResult] = []
        for t, r in zip(tasks, pool.map(_run, tasks, chunksize=1)):
            results.append(r)
            if progress is not None:
                progress(t)
        return results


def run_all(scenario: Scenario, policies: Sequence[str], seeds: Sequence[int],
            hours: dict[str, float] | None = None, prior: Scenario | None = None, jobs: int = 1,
            progress: Progress | None = None,
            initial_tables: str | None = None) -> dict[str, list[RunResult]]:
    """Every policy on the same seeds (as ``loop.compare.run_many``), each run started from
    ``initial_tables`` if given."""
    if prior is not None:
        check_same_structure(scenario, prior)
    tasks: list[Task] = [(scenario, prior, p, s, hours, initial_tables) for p in policies for s in seeds]
    done = run_tasks(tasks, jobs, None if progress is None else (lambda t: progress(t[2], t[3])))
    out: dict[str, list[RunResult]] = {p: [] for p in policies}
    for t, r in zip(tasks, done):
        out[t[2]].append(r)
    return out


def learning_curve(scenario: Scenario, policies: Sequence[str], seeds: Sequence[int],
                   explore_hours: Sequence[float], exploit_hours: float | None = None,
                   prior: Scenario | None = None, jobs: int = 1,
                   progress: Progress | None = None, initial_tables: str | None = None) -> dict[str, Any]:
    """The exploit phase's secure fraction (and Wb, depletions) after each length of exploring."""
    if prior is not None:
        check_same_structure(scenario, prior)
    told = prior or scenario
    xh = told.personality.exploit.hours if exploit_hours is None else exploit_hours
    tasks: list[Task] = [(scenario, prior, p, s, {"explore": h, "exploit": xh}, initial_tables)
                         for p in policies for h in explore_hours for s in seeds]
    done = run_tasks(tasks, jobs, None if progress is None else (lambda t: progress(t[2], t[3])))
    by: dict[tuple[str, float], list[RunResult]] = {}
    for t, r in zip(tasks, done):
        assert t[4] is not None
        by.setdefault((t[2], t[4]["explore"]), []).append(r)
    curves = []
    for p in policies:
        points = []
        for h in explore_hours:
            phases = summarise(by[(p, h)])
            exploit = phases["exploit"]
            points.append({"explore_hours": h, **{k: exploit[k] for k in (
                "secure_fraction", "secure_fraction_ci95", "wellbeing_mean", "wellbeing_ci95",
                "depletions")}, "explore_secure_fraction": phases["explore"]["secure_fraction"]})
        curves.append({"policy": p, "points": points})
    return {"scenario": scenario.name, "prior": told.name, "seeds": len(seeds), "exploit_hours": xh,
            "curves": curves}
