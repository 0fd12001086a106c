"""How often the model-based learner reports a change of the world's numbers when nothing
changed, and how soon it finds one that did.

    python bench/false_alarms.py [--seeds N] [--hours H] [--worlds lab,lab_real,...] [--jobs J]

False alarms: each world (unchanging: no ``[[drift]]``) is lived ``H`` robot-hours per seed
by ``model-based`` told the truth, in the simulator; every change its estimator reports (a
number's last window against what came before, ``planning.number_fits``) is a false alarm.
Printed: the alarms per 1,000 robot-hours per number the estimator tests, and the worst seed.
The first ``--settle`` hours are left out of the count: a number's first windows are
compared with the prior's hour of few measurements.

Detection: the lab whose dance drains 20 % more from hour 20 (``--step-hours``): the robot
time from the step to the first change it reports, over the same seeds.
"""

from __future__ import annotations

import argparse
from concurrent.futures import ProcessPoolExecutor
from importlib import resources

from maggie_hw.planning.estimator import Estimator
from maggie_hw.runs.many import simulate
from maggie_hw.scenario import load_scenario, parse_scenario
from maggie_hw.scenario.model import Scenario

STEP = """
[[drift]]
at_hours = {at}

[drift.set]
"objects.music.actions.dance.level_rates.battery" = -3.6
"""


def stepped_lab(at_hours: float) -> Scenario:
    """The lab, its dance draining -3.6 %/min (20 % more than -3.0) from ``at_hours`` on."""
    text = (resources.files("maggie_hw") / "scenarios" / "lab.toml").read_text()
    return parse_scenario(text + STEP.format(at=at_hours), source="<the lab, its dance stepped>")


def changes_of(task: tuple[Scenario, int, float]) -> list[tuple[float, str]]:
    """(robot hour, number) of every change one run's estimator reported."""
    world, seed, hours = task
    r = simulate(world, "model-based", seed, hours={"explore": 1.0, "exploit": hours - 1.0})
    assert r.agent is not None
    est = r.agent.policy.planner.estimator       # type: ignore[attr-defined]
    return [(c.time_s / 3600.0, c.key) for c in est.changes if c.key != "world"]


def tested_numbers(world: Scenario) -> int:
    """How many numbers the estimator tests for a change (every estimate it makes)."""
    return len(Estimator(world).fit([]).items)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--hours", type=float, default=50.0, help="robot-hours of each run")
    ap.add_argument("--settle", type=float, default=2.0, help="first robot-hours not counted")
    ap.add_argument("--worlds", default="lab,lab_real,lab_field,lab_elsewhere")
    ap.add_argument("--step-hours", type=float, default=20.0)
    ap.add_argument("--jobs", type=int, default=2)
    a = ap.parse_args()
    worlds = [load_scenario(n) for n in a.worlds.split(",")]
    step = stepped_lab(a.step_hours)
    tasks = [(w, s, a.hours) for w in worlds for s in range(a.seeds)]
    tasks += [(step, s, a.step_hours + 6.0) for s in range(a.seeds)]
    with ProcessPoolExecutor(a.jobs) as pool:
        found = list(pool.map(changes_of, tasks))
    print(f"false alarms: {a.seeds} seeds x {a.hours:g} robot-hours per world, model-based told the truth, "
          f"the first {a.settle:g} h not counted")
    print("| world | numbers tested | robot-hours | alarms | per 1,000 robot-hours per number | worst seed |")
    print("|---|---|---|---|---|---|")
    for wi, w in enumerate(worlds):
        runs = found[wi * a.seeds:(wi + 1) * a.seeds]
        alarms = [sum(1 for h, _ in r if h >= a.settle) for r in runs]
        hours = a.seeds * (a.hours - a.settle)
        numbers = tested_numbers(w)
        rate = 1000.0 * sum(alarms) / (hours * numbers)
        print(f"| {w.name} | {numbers} | {hours:,.0f} | {sum(alarms)} | {rate:.3f} | {max(alarms)} |")
    delays = []
    for r in found[len(worlds) * a.seeds:]:
        after = [h - a.step_hours for h, _ in r if h >= a.step_hours]
        before = [h for h, _ in r if a.settle <= h < a.step_hours]
        delays.append((min(after) if after else None, len(before)))
    got = sorted(d for d, _ in delays if d is not None)
    print(f"\nthe dance's drain 20 % more from hour {a.step_hours:g}: found in {len(got)} of {a.seeds} runs"
          + (f", after {got[0]:.2f} to {got[-1]:.2f} robot-hours (median {got[len(got) // 2]:.2f})"
             if got else "") + f"; false alarms before the step: {sum(b for _, b in delays)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
