"""How fast the fast simulator runs the paper's protocol, and where the time goes.

Runs full protocols (6 h explore + 6 h exploit of robot time by default) on one core and
prints simulated robot-seconds per wall-second (the ratio to real time) and microseconds
per decision for each policy. The baseline, measured in the same run, is the world alone
replaying the very same actions without any decision system: the ratio of the full loop
to it says how much of the time the decision system takes. For ``model-based`` the wall
time per robot-hour is split into acting (choosing from the plan, keeping the experience)
and planning (estimating and planning in the simulator: on the robot that is separate work).

    python bench/sim_speed.py [--seeds N] [--scenario NAME|FILE] [--policies oql,random]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from maggie_hw.runs.many import simulate
from maggie_hw.scenario import load_scenario
from maggie_hw.sim.world import World
from maggie_hw.vocabulary import seeds_for


def timed_protocols(scenario, policy: str, seeds: list[int]) -> tuple[float, float, int, float]:
    """(wall s, robot s, decisions, of the wall s planning) of full protocol runs."""
    wall = robot = planning = 0.0
    decisions = 0
    for seed in seeds:
        t0 = time.perf_counter()
        r = simulate(scenario, policy, seed)
        wall += time.perf_counter() - t0
        robot += sum(m.duration_s for m in r.phases.values())
        decisions += sum(m.decisions for m in r.phases.values())
        planner = getattr(r.agent.policy, "planner", None) if r.agent is not None else None
        planning += getattr(planner, "seconds", 0.0)
    return wall, robot, decisions, planning


def world_alone(scenario, policy: str, seeds: list[int]) -> tuple[float, float]:
    """(wall s of the world replaying each run's actions, wall s of the same runs in full)."""
    replay_wall = 0.0
    for seed in seeds:
        steps: list = []
        simulate(scenario, policy, seed, on_step=steps.append)
        actions = [st.decision.action for st in steps]
        world_seed, _ = seeds_for(seed)
        world = World(scenario, np.random.default_rng(world_seed))
        t0 = time.perf_counter()
        for a in actions:
            world.run(a)
        replay_wall += time.perf_counter() - t0
    return replay_wall, timed_protocols(scenario, policy, seeds)[0]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--scenario", default="lab")
    parser.add_argument("--policies", default="oql,flat,no-collateral,random,model-based")
    args = parser.parse_args()
    scenario = load_scenario(args.scenario)
    seeds = list(range(args.seeds))
    simulate(scenario, "oql", 10_000)            # warm caches and imports
    print(f"sim_speed: scenario {scenario.name}, {len(seeds)} seeds per policy, "
          f"protocol {scenario.personality.explore.hours:g} h explore + "
          f"{scenario.personality.exploit.hours:g} h exploit, one core")
    print(f"{'policy':<14} {'x real time':>14} {'us/decision':>12} {'decisions/run':>14} "
          f"{'wall ms / robot-h':>18}")
    split = []
    for policy in args.policies.split(","):
        wall, robot, decisions, planning = timed_protocols(scenario, policy, seeds)
        print(f"{policy:<14} {robot / wall:>14,.0f} {wall / decisions * 1e6:>12.1f} "
              f"{decisions / len(seeds):>14.0f} {wall / (robot / 3600) * 1e3:>18.1f}")
        if planning:
            acting = wall - planning
            split.append(f"{policy}: acting {acting / decisions * 1e6:.1f} us/decision "
                         f"({acting / (robot / 3600) * 1e3:.1f} ms per robot-hour), planning "
                         f"{planning / (robot / 3600) * 1e3:.0f} ms per robot-hour "
                         f"({planning / len(seeds):.1f} s per 12 h run)")
    for line in split:
        print(line)
    replay, full = world_alone(scenario, "oql", seeds)
    print(f"baseline (same run): the world alone replaying oql's actions takes "
          f"{replay / full:.2f} of the full loop's time; the decision system (perceive, "
          f"select, learn) and the loop take the other {1 - replay / full:.2f}")


if __name__ == "__main__":
    main()
