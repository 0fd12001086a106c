"""Drift: how fast a robot that has lived a day in the lab follows the world when it changes.

``lab_drift`` is the lab until hour 24, then lab_field's numbers (a battery that drains 1.5
times faster, 8-minute CDs, a 90 s dance, calm growing 1.5 times faster). A robot told the
lab explores it for an hour and exploits it for 31 more: the secure fraction in each of the
8 robot-hours after the change, beside a robot started fresh in lab_field (told the lab,
exploring for an hour, then exploiting), hour for hour. Mean ± 95 % CI over the seeds; the
last column pools hours 3-8 (each seed's mean over them). Also: how many of the robot's
numbers were found to have changed, and when the first was.

    python bench/drift.py [--seeds 10] [--policies model-based] [--jobs 2]
"""

from __future__ import annotations

import argparse
import sys
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from maggie_hw.decision.model_based import ModelBasedPolicy
from maggie_hw.loop.stats import mean_ci95
from maggie_hw.planning.planner import SimPlanner
from maggie_hw.runs.many import simulate
from maggie_hw.scenario import load_scenario
from maggie_hw.ui.tables import plus_minus

AFTER = 8                  # robot-hours followed after the change


def hourly(job: tuple[str, str, int, float, float]) -> tuple[list[float], list[float]]:
    """(secure fraction per robot-hour, hours at which a number was found changed)."""
    world_name, policy, seed, explore, exploit = job
    world, lab = load_scenario(world_name), load_scenario("lab")
    hours = int(explore + exploit)
    secure, length = np.zeros(hours), np.zeros(hours)

    def on_step(step) -> None:
        h = int(step.before.time_s // 3600)
        if h < hours:
            secure[h] += step.info["secure_s"]
            length[h] += step.info["duration_s"]

    result = simulate(world, policy, seed, hours={"explore": explore, "exploit": exploit}, prior=lab,
                      on_step=on_step)
    changes: list[float] = []
    agent = result.agent
    if agent is not None and isinstance(agent.policy, ModelBasedPolicy) \
            and isinstance(agent.policy.planner, SimPlanner):
        changes = [c.time_s / 3600 for c in agent.policy.planner.estimator.changes if c.key != "world"]
        changes += [-c.time_s / 3600 for c in agent.policy.planner.estimator.changes if c.key == "world"]
    return list(secure / np.maximum(length, 1e-9)), changes


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seeds", type=int, default=10)
    p.add_argument("--policies", default="model-based")
    p.add_argument("--jobs", type=int, default=2)
    a = p.parse_args()
    drift = load_scenario("lab_drift")
    at = int(drift.drift[0].at_s // 3600)
    start = time.perf_counter()
    rows: dict[str, list[list[float]]] = {}
    found: dict[str, list[list[float]]] = {}
    with ProcessPoolExecutor(a.jobs) as pool:
        for policy in a.policies.split(","):
            lived = list(pool.map(hourly, [("lab_drift", policy, s, 1.0, at + AFTER - 1.0)
                                           for s in range(a.seeds)]))
            rows[f"{policy}, a day in the lab, then the change"] = [r[at:at + AFTER] for r, _ in lived]
            found[policy] = [c for _, c in lived]
            fresh = list(pool.map(hourly, [("lab_field", policy, s, 1.0, AFTER - 1.0)
                                           for s in range(a.seeds)]))
            rows[f"{policy}, fresh in lab_field"] = [r for r, _ in fresh]
            print(f"  {policy}: done ({time.perf_counter() - start:.0f} s)", file=sys.stderr,
                  flush=True)
    print(f"drift: lab_drift's numbers change at hour {at}; secure area % per robot-hour after it, "
          f"beside a robot fresh in the new numbers; learners told the lab, {a.seeds} seeds "
          f"({time.perf_counter() - start:.0f} s)")
    print("| robot | " + " | ".join(f"h{h + 1}" for h in range(AFTER)) + f" | h3-{AFTER} |")
    print("|---|" + "---:|" * (AFTER + 1))
    for name, runs in rows.items():
        cols = [mean_ci95([r[h] for r in runs]) for h in range(AFTER)]
        pooled = mean_ci95([float(np.mean(r[2:])) for r in runs])
        print(f"| {name} | " + " | ".join(plus_minus(m, ci, 100.0, 1) for m, ci in [*cols, pooled]) + " |")
    for policy, changes in found.items():
        if any(changes):                    # a number's change at +t h, the world's at -t h
            after = [[t - at for t in c if t >= at] for c in changes]
            world = [[-t - at for t in c if t < 0 and -t >= at] for c in changes]
            firsts = [min(c) for c in after if c]
            worlds = [min(c) for c in world if c]
            print(f"{policy}: numbers found changed after the change: {np.mean([len(c) for c in after]):.1f} "
                  f"per run, the first {np.mean(firsts) * 60:.0f} min after it on average "
                  f"({len(firsts)} of {len(after)} runs); the world as a whole "
                  f"{np.mean(worlds) * 60:.0f} min after it ({len(worlds)} runs); "
                  "numbers found changed before it: "
                  f"{np.mean([sum(1 for t in c if 0 <= t < at) for c in changes]):.2f} per run")


if __name__ == "__main__":
    main()
