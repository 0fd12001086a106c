"""The best fixed policy we find for a world: what the model-based learner is measured against.

    python bench/best_fixed.py [--scenario lab_elsewhere] [--prior lab] [--restarts K] [--seeds N]

A fixed policy is a plan that no longer changes. The candidates: the planner's plans made
from the world's own (true) numbers, with four times the shipped budget (8 rounds of 5,000
decisions, each plan tried 4 x 6 h), from K seeds; and the plan made from the prior's
numbers (what a robot told the prior would do without learning). Each is run greedily on
the world for N runs of 12 h from the start, and its secure fraction measured in the last
6 h (where the exploit phase of the protocol is); the table gives mean ± 95 % CI.
"""

from __future__ import annotations

import argparse
from dataclasses import replace

import numpy as np

from maggie_hw.decision.layout import ActionLayout
from maggie_hw.loop.stats import mean_ci95
from maggie_hw.planning.planner import SimPlanner, greedy_action
from maggie_hw.scenario import load_scenario
from maggie_hw.sim.world import World


def strong(world):
    """``world`` with four times the shipped planning budget: 8 rounds of 5,000 decisions,
    each plan tried 4 x 6 h."""
    big = replace(world.personality.model_based, plan_rounds=8, plan_decisions=5000, plan_check_runs=4)
    return replace(world, personality=replace(world.personality, model_based=big))


def second_half_secure(world_scenario, abstraction, plan, seed: int, hours: float = 12.0) -> float:
    layout = ActionLayout(world_scenario)
    rng = np.random.default_rng(seed)
    world = World(world_scenario, rng)
    obs = world.observation()
    half = None
    while world.t < hours * 3600.0:
        if half is None and world.t >= hours * 1800.0:
            world.take_metrics()
            half = world.t
        world.run(greedy_action(layout, abstraction, plan, obs, rng))
        obs = world.observation()
    return world.take_metrics().secure_fraction


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--scenario", default="lab_elsewhere")
    p.add_argument("--prior", default="lab")
    p.add_argument("--restarts", type=int, default=4)
    p.add_argument("--seeds", type=int, default=20)
    a = p.parse_args()
    world = load_scenario(a.scenario)
    prior = load_scenario(a.prior)
    planning = strong(world)
    candidates = []
    for k in range(a.restarts):
        planner = SimPlanner(planning, np.random.SeedSequence([21, k]))
        q = planner.values_for(planner.planning_world(planning))[0]
        candidates.append((f"planned on {world.name}'s numbers, seed {k}", planner, q))
    planner = SimPlanner(prior, np.random.SeedSequence([21, 0]))
    candidates.append((f"planned on {prior.name}'s numbers", planner,
                       planner.values_for(planner.planning_world(prior))[0]))
    print(f"best fixed policy on {world.name}: secure area % in hours 6-12, {a.seeds} runs each")
    best = None
    for name, planner, q in candidates:
        m, ci = mean_ci95([second_half_secure(world, planner.abstraction, q, 1000 + s)
                           for s in range(a.seeds)])
        print(f"  {name:<44} {100 * m:6.1f} ± {100 * ci:.1f}", flush=True)
        if best is None or m > best[1]:
            best = (name, m, ci)
    assert best is not None
    print(f"best: {best[0]}, {100 * best[1]:.1f} ± {100 * best[2]:.1f} %")


if __name__ == "__main__":
    main()
