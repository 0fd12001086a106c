"""Protocol runs on the fast simulator by policy name: one (``simulate``), or many on all the
cores asked for.

``run_all`` runs every policy on the same seeds, spread over ``jobs`` processes; the results
are the same, run for run, whatever the number of processes (each run is seeded by its own
seed alone). ``learning_curve`` is the exploit phase's figures against the hours explored
before it. The protocol checks that a prior has the world's structure (``loop.experiment``).
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

from maggie_hw.loop.experiment import RunResult, run_protocol
from maggie_hw.loop.step import StepHook
from maggie_hw.loop.summary import summarise
from maggie_hw.runs.registry import policy_factory
from maggie_hw.scenario.model import Scenario
from maggie_hw.sim.env import SimEnv

RunDone = Callable[[str, int, float], None]          # policy, seed, the run's work
# world, prior, policy, seed, hours, initial tables
Task = tuple[Scenario, Scenario | None, str, int, dict[str, float] | None, str | None]

# The cost of a robot-hour of each policy against the paper's (bench/sim_speed.py: about 7
# with a planner); a progress bar counts work, and a model-based run is worth several.
RELATIVE_COST = {"model-based": 7.0}


def task_work(task: Task) -> float:
    """A run's work: its robot-hours times its policy's relative cost."""
    world, prior, policy, _, hours, _ = task
    told = (prior or world).personality
    h = hours or {}
    robot_h = h.get("explore", told.explore.hours) + h.get("exploit", told.exploit.hours)
    return max(robot_h, 1e-3) * RELATIVE_COST.get(policy, 1.0)


def _reporting(progress: RunDone) -> Callable[[Task], None]:
    return lambda t: progress(t[2], t[3], task_work(t))


def all_tasks(world: Scenario, policies: Sequence[str], seeds: Sequence[int],
              hours: dict[str, float] | None = None, prior: Scenario | None = None,
              initial_tables: str | None = None) -> list[Task]:
    """The runs of ``run_all``, in order."""
    return [(world, prior, p, s, hours, initial_tables) for p in policies for s in seeds]


def curve_tasks(world: Scenario, policies: Sequence[str], seeds: Sequence[int],
                explore_hours: Sequence[float], exploit_hours: float | None = None,
                prior: Scenario | None = None, initial_tables: str | None = None) -> list[Task]:
    """The runs of ``learning_curve``, in order."""
    xh = (prior or world).personality.exploit.hours if exploit_hours is None else exploit_hours
    return [(world, prior, p, s, {"explore": h, "exploit": xh}, initial_tables)
            for p in policies for h in explore_hours for s in seeds]


def simulate(world: Scenario, policy: str, seed: int, hours: dict[str, float] | None = None,
             on_step: StepHook | None = None, prior: Scenario | None = None,
             initial_tables: str | Path | None = None) -> RunResult:
    """One run of the protocol on a fresh simulated ``world``, the learner told ``prior``
    and started from ``initial_tables``."""
    return run_protocol(world, policy_factory(policy, initial_tables), seed, SimEnv(world),
                        hours=hours, on_step=on_step, prior=prior)


def _run(task: Task) -> RunResult:
    world, prior, policy, seed, hours, initial = task
    result = simulate(world, policy, seed, hours=hours, prior=prior, initial_tables=initial)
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


def run_all(world: Scenario, policies: Sequence[str], seeds: Sequence[int],
            hours: dict[str, float] | None = None, prior: Scenario | None = None, jobs: int = 1,
            progress: RunDone | None = None,
            initial_tables: str | None = None) -> dict[str, list[RunResult]]:
    """Every policy on the same seeds, each run started from ``initial_tables`` if given."""
    tasks = all_tasks(world, policies, seeds, hours, prior, initial_tables)
    done = run_tasks(tasks, jobs, None if progress is None else _reporting(progress))
    out: dict[str, list[RunResult]] = {p: [] for p in policies}
    for t, r in zip(tasks, done):
        out[t[2]].append(r)
    return out


def learning_curve(world: Scenario, policies: Sequence[str], seeds: Sequence[int],
                   explore_hours: Sequence[float], exploit_hours: float | None = None,
                   prior: Scenario | None = None, jobs: int = 1,
                   progress: RunDone | None = None, initial_tables: str | None = None) -> dict[str, Any]:
    """The exploit phase's secure fraction (and Wb, depletions) after each length of exploring."""
    told = prior or world
    xh = told.personality.exploit.hours if exploit_hours is None else exploit_hours
    tasks = curve_tasks(world, policies, seeds, explore_hours, xh, prior, initial_tables)
    done = run_tasks(tasks, jobs, None if progress is None else _reporting(progress))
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
                "secure_fraction", "secure_fraction_interval", "wellbeing_mean", "wellbeing_ci95",
                "depletions")}, "explore_secure_fraction": phases["explore"]["secure_fraction"]})
        curves.append({"policy": p, "points": points})
    return {"scenario": world.name, "prior": told.name, "seeds": len(seeds), "exploit_hours": xh,
            "curves": curves}
