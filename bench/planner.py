"""How good are the plans of the model-based learner's planner, and why it is built as it is.

    python bench/planner.py [--plans N] [--runs R] [--scenarios lab,lab_elsewhere]
    python bench/planner.py --family docks --counts 1,2,5,10 [--plans N] [--runs R]

Plans each scenario from its own (true) numbers with several designs of the planner, N plans
per design (different seeds), and tries each plan greedily for R runs of 6 h from the start
(the same runs for every plan): the mean and the worst plan's time in the secure area, and
the wall time of a plan. The designs, from the first one tried to the one shipped:

  one round, 3 h       random samples only, one half-life of 3 h
  4 rounds, 3 h        policy iteration on samples (rounds following the latest plan)
  4 rounds, 9 min      ... looking 9 minutes ahead (half-life 0.15 h)
  shipped              4 rounds, half-lives 4.5, 9 and 18 min each tried, the best kept

With ``--family`` the shipped planner is run on generated worlds of growing size instead
(``maggie scenario generate``): the lab plus K extra objects that all matter (docks) or
none do (distractors), with the states it reached and the cost of a plan against K.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace

import numpy as np

from maggie_hw.planning.planner import SimPlanner, try_plan
from maggie_hw.scenario import load_scenario, parse_scenario
from maggie_hw.scenario.families import FAMILIES, generate
from maggie_hw.scenario.model import Scenario

DESIGNS = {
    "one round, 3 h": dict(plan_rounds=1, half_lives_h=(3.0,)),
    "4 rounds, 3 h": dict(plan_rounds=4, half_lives_h=(3.0,)),
    "4 rounds, 9 min": dict(plan_rounds=4, half_lives_h=(0.15,)),
    "shipped": dict(),
}


def with_settings(s: Scenario, **changes: object) -> Scenario:
    mb = replace(s.personality.model_based, **changes)
    return replace(s, personality=replace(s.personality, model_based=mb))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--plans", type=int, default=4)
    p.add_argument("--runs", type=int, default=12)
    p.add_argument("--scenarios", default="lab,lab_elsewhere")
    p.add_argument("--family", choices=FAMILIES, help="plan generated worlds of growing size")
    p.add_argument("--counts", default="1,2,5,10", help="extra objects, with --family (default: %(default)s)")
    a = p.parse_args()
    runs = [np.random.SeedSequence([5, k]) for k in range(a.runs)]
    if a.family:
        try:
            counts = [int(c) for c in a.counts.split(",")]
        except ValueError:
            p.error(f"--counts: expected comma-separated integers, got {a.counts!r}")
        by_size(a.family, counts, a.plans, runs)
        return
    print(f"planner: {a.plans} plans per design, each tried {a.runs} x 6 h from the start")
    print(f"{'scenario':<15} {'design':<17} {'secure mean':>11} {'worst plan':>10} {'s / plan':>9}")
    for name in a.scenarios.split(","):
        world = load_scenario(name)
        for design, changes in DESIGNS.items():
            scenario = with_settings(world, **changes)
            _, secure, wall, _ = plans_tried(scenario, a.plans, runs)
            print(f"{name:<15} {design:<17} {np.mean(secure):>11.3f} {np.min(secure):>10.3f} "
                  f"{wall / a.plans:>9.2f}", flush=True)


def plans_tried(scenario: Scenario, plans: int, runs: list[np.random.SeedSequence]
                ) -> tuple[SimPlanner, list[float], float, list[int]]:
    """``plans`` plans of ``scenario`` from its own numbers (seeds 11, k), each tried greedily
    on ``runs``: (the last planner, secure fraction per plan, wall s in all, states reached)."""
    secure, wall, states = [], 0.0, []
    for k in range(plans):
        planner = SimPlanner(scenario, np.random.SeedSequence([11, k]))
        t0 = time.perf_counter()
        q, _ = planner.values_for(planner.world_scenario)
        wall += time.perf_counter() - t0
        states.append(len(q.index))
        secure.append(try_plan(planner.world_scenario, planner.abstraction, q, 6.0, runs))
    return planner, secure, wall, states


def by_size(family: str, counts: list[int], plans: int, runs: list[np.random.SeedSequence]) -> None:
    """The shipped planner on the lab plus K objects of ``family``, from the true numbers."""
    print(f"planner on {family}: {plans} plans per size, each tried {len(runs)} x 6 h from the start")
    print(f"{'extra':>5} {'planned objects':>15} {'actions':>7} {'decisions/round':>15} "
          f"{'states reached':>14} {'secure mean':>11} {'worst plan':>10} {'s / plan':>9}")
    for k in counts:
        world = parse_scenario(generate(family, k), source=f"<{family} {k}>")
        planner, secure, wall, states = plans_tried(world, plans, runs)
        st = world.personality.model_based
        na = len(planner.planned_actions)
        print(f"{k:>5} {len(planner.planned_objects):>15} {na:>7} "
              f"{max(st.plan_decisions, st.plan_decisions_per_action * na):>15,} "
              f"{np.mean(states):>14,.0f} {np.mean(secure):>11.3f} {np.min(secure):>10.3f} "
              f"{wall / plans:>9.2f}", flush=True)


if __name__ == "__main__":
    main()
