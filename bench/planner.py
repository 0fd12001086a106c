"""How good and how fast the plans of the model-based learner's planner are, beside the
planner as it was first built, and why it is built as it is.

    python bench/planner.py [--plans N] [--runs R] [--worlds lab,lab_elsewhere,docks:1,docks:10]
    python bench/planner.py --designs [--plans N] [--runs R] [--worlds lab,lab_elsewhere]
    python bench/planner.py --family docks --counts 1,2,5,10 [--plans N] [--runs R]

Plans each world from its own (true) numbers, N plans per planner (different seeds), and
tries each plan greedily for R runs of 6 h from the start (the same runs for every plan, in
the Python world): the mean and the worst plan's time in the secure area, and the CPU time
of a plan on one core (process time: what a loaded machine's other work does not inflate).
A world is a bundled scenario or ``FAMILY:K`` (``maggie scenario generate``: the lab plus K
more docks or distractors). The two planners, measured in the same run:

  reference   the planner as first built: skills sampled and plans tried in the Python
              world, each policy solved densely from scratch, 4 rounds, plan_epsilon 0.1
  shipped     the compiled world (planning.fast_world), one model per round solved for each
              half-life from the last one's policy (dense up to 256 states, sparse beyond),
              up to 8 rounds (at least 4; it stops when two find nothing better), epsilon 0.2

With ``--designs`` the steps from the first design tried to the one shipped instead:

  one round, 3 h       random samples only, one half-life of 3 h
  4 rounds, 3 h        policy iteration on samples (rounds following the latest plan)
  4 rounds, 9 min      ... looking 9 minutes ahead (half-life 0.15 h)
  shipped              half-lives 4.5, 9 and 18 min each tried, the best kept

With ``--family`` the shipped planner is run on generated worlds of growing size: the states
it reached and the cost of a plan against K.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace

import numpy as np

from maggie_hw.errors import ConfigError, MaggieError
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
REFERENCE = dict(plan_rounds=4, plan_epsilon=0.1)      # the first planner's settings


def with_settings(s: Scenario, **changes: object) -> Scenario:
    mb = replace(s.personality.model_based, **changes)
    return replace(s, personality=replace(s.personality, model_based=mb))


def world_named(name: str) -> Scenario:
    """A bundled scenario or file, or ``FAMILY:K``: a generated one."""
    family, _, count = name.partition(":")
    if count:
        if family not in FAMILIES or not count.isdigit():
            raise ConfigError(f"--worlds: {name!r} is not NAME or FAMILY:K (families: {', '.join(FAMILIES)})")
        return parse_scenario(generate(family, int(count)), source=f"<{name}>")
    return load_scenario(name)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--plans", type=int, default=6,
                   help="plans per planner and world (default: %(default)s)")
    p.add_argument("--runs", type=int, default=12,
                   help="6 h runs each plan is tried for (default: %(default)s)")
    p.add_argument("--worlds", help="comma-separated (default: lab,lab_elsewhere,docks:1,docks:10; "
                                    "with --designs lab,lab_elsewhere)")
    p.add_argument("--designs", action="store_true", help="the designs that led to the shipped one")
    p.add_argument("--family", choices=FAMILIES, help="plan generated worlds of growing size")
    p.add_argument("--counts", default="1,2,5,10", help="extra objects, with --family (default: %(default)s)")
    a = p.parse_args()
    if a.plans < 1 or a.runs < 1:
        p.error("--plans and --runs must be at least 1")
    runs = [np.random.SeedSequence([5, k]) for k in range(a.runs)]
    if a.family:
        try:
            counts = [int(c) for c in a.counts.split(",")]
        except ValueError:
            p.error(f"--counts: expected comma-separated integers, got {a.counts!r}")
        by_size(a.family, counts, a.plans, runs)
        return
    default = "lab,lab_elsewhere" if a.designs else "lab,lab_elsewhere,docks:1,docks:10"
    try:
        worlds = [(name, world_named(name)) for name in (a.worlds or default).split(",")]
    except MaggieError as e:                           # a name that is no world: one line, status 2
        p.error(str(e))
    rows = {design: (changes, False) for design, changes in DESIGNS.items()} if a.designs else \
        {"reference": (REFERENCE, True), "shipped": ({}, False)}
    print(f"planner: {a.plans} plans per planner, each tried {a.runs} x 6 h from the start; "
          f"CPU s of one core per plan")
    print(f"{'world':<15} {'planner':<17} {'states':>6} {'secure mean':>11} {'worst plan':>10} "
          f"{'s / plan':>9}")
    for name, world in worlds:
        for design, (changes, reference) in rows.items():
            scenario = with_settings(world, **changes)
            _, secure, cpu, states = plans_tried(scenario, a.plans, runs, reference)
            print(f"{name:<15} {design:<17} {np.mean(states):>6,.0f} {np.mean(secure):>11.3f} "
                  f"{np.min(secure):>10.3f} {cpu / a.plans:>9.3f}", flush=True)


def plans_tried(scenario: Scenario, plans: int, runs: list[np.random.SeedSequence],
                reference: bool = False) -> tuple[SimPlanner, list[float], float, list[int]]:
    """``plans`` plans of ``scenario`` from its own numbers (seeds 11, k), each tried greedily
    on ``runs``: (the last planner, secure fraction per plan, CPU s in all, states reached).
    A first plan, not counted, loads the compiled world's functions."""
    if not reference:
        warm = SimPlanner(scenario, np.random.SeedSequence([0]))
        warm.values_for(warm.world_scenario)
    secure, cpu, states = [], 0.0, []
    for k in range(plans):
        planner = SimPlanner(scenario, np.random.SeedSequence([11, k]), reference=reference)
        t0 = time.process_time()
        q, _ = planner.values_for(planner.world_scenario)
        cpu += time.process_time() - t0
        states.append(len(q.index))
        secure.append(try_plan(planner.world_scenario, planner.abstraction, q, 6.0, runs))
    return planner, secure, cpu, states


def by_size(family: str, counts: list[int], plans: int, runs: list[np.random.SeedSequence]) -> None:
    """The shipped planner on the lab plus K objects of ``family``, from the true numbers."""
    print(f"planner on {family}: {plans} plans per size, each tried {len(runs)} x 6 h from the start")
    print(f"{'extra':>5} {'planned objects':>15} {'actions':>7} {'decisions/round':>15} "
          f"{'states reached':>14} {'secure mean':>11} {'worst plan':>10} {'s / plan':>9}")
    for k in counts:
        world = parse_scenario(generate(family, k), source=f"<{family} {k}>")
        planner, secure, cpu, states = plans_tried(world, plans, runs)
        st = world.personality.model_based
        na = len(planner.planned_actions)
        print(f"{k:>5} {len(planner.planned_objects):>15} {na:>7} "
              f"{max(st.plan_decisions, st.plan_decisions_per_action * na):>15,} "
              f"{np.mean(states):>14,.0f} {np.mean(secure):>11.3f} {np.min(secure):>10.3f} "
              f"{cpu / plans:>9.3f}", flush=True)


if __name__ == "__main__":
    main()
