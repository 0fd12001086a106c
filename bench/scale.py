"""What a decision costs as the world grows: the lab plus N distractor objects.

For N = 3, 10, 100, 1,000 and 10,000 objects (the lab's own 3, then the lab plus N - 3
lamps from ``maggie scenario generate --family distractors``) runs the same number of
decisions of each policy on the fast simulator and reports microseconds per decision —
select (eqs 12-16) plus learn (eqs 9-11) — with the world's own time left out, the memory
the decision system holds, and each figure's ratio to N = 3 measured in the same run.
``model-based`` is reported twice: acting (choosing from the plan, keeping the experience:
what the robot's control loop pays) and planning (estimating and planning in the simulator:
separate work on the robot), per decision. The first two decisions, which set up what is then
kept up to date, is not timed.

    python bench/scale.py [--sizes 3,10,100,1000,10000] [--decisions 1500] [--policies oql,flat,model-based]
"""

from __future__ import annotations

import argparse
import statistics
import time
import tracemalloc

from maggie_hw.decision.agent import Agent
from maggie_hw.runs.registry import policy_factory
from maggie_hw.scenario import load_scenario, parse_scenario
from maggie_hw.scenario.families import generate
from maggie_hw.scenario.model import Scenario
from maggie_hw.sim.env import SimEnv
from maggie_hw.vocabulary import LEARNED_FROM, policy_seed, seeds_for

LAB_OBJECTS = 3


def world_of(n: int) -> Scenario:
    if n <= LAB_OBJECTS:
        return load_scenario("lab")
    return parse_scenario(generate("distractors", n - LAB_OBJECTS), source=f"<lab + {n - LAB_OBJECTS}>")


def build(scenario: Scenario, policy: str, seed: int) -> tuple[Agent, SimEnv]:
    world_seed, agent_rng = seeds_for(seed)
    agent = Agent(scenario, policy_factory(policy)(scenario, policy_seed(seed)), agent_rng)
    return agent, SimEnv(scenario)


def memory_bytes(scenario: Scenario, policy: str) -> int:
    """Bytes allocated to build the decision system (layout, tables, the prior's plan)."""
    tracemalloc.start()
    agent, _ = build(scenario, policy, 0)
    size = tracemalloc.get_traced_memory()[0]
    tracemalloc.stop()
    del agent
    return size


BLOCK = 100          # decisions per timed block; the median block is reported


def timed_decisions(scenario: Scenario, policy: str, decisions: int, seed: int = 1) -> dict[str, float]:
    """Run ``decisions`` decisions (the first half exploring, the rest exploiting); returns µs
    per decision of select + learn (the median over blocks of 100 decisions, so a moment of
    load on a shared machine does not move it) with planning left out, planning per decision
    (its total), and what the tables hold after."""
    agent, env = build(scenario, policy, seed)
    planner = getattr(agent.policy, "planner", None)
    obs, _ = env.reset(seed=seeds_for(seed)[0])
    for _ in range(2):                                  # one-time set-up, not timed
        first = agent.decide(obs)
        after, reward, _, _, info = env.step(first.action)
        if info["status"] in LEARNED_FROM:
            agent.learn(obs, first.action, reward, after, info)
        obs = after
    planning_total = 0.0
    blocks: list[float] = []
    spent = 0.0
    for k in range(decisions):
        if k == decisions // 2:
            agent.set_phase("exploit")
        planned = getattr(planner, "seconds", 0.0)
        t0 = time.perf_counter()
        decision = agent.decide(obs)
        spent += time.perf_counter() - t0
        after, reward, _, _, info = env.step(decision.action)
        if info["status"] in LEARNED_FROM:
            t0 = time.perf_counter()
            agent.learn(obs, decision.action, reward, after, info)
            spent += time.perf_counter() - t0
        planning = getattr(planner, "seconds", 0.0) - planned
        spent -= planning
        planning_total += planning
        obs = after
        if (k + 1) % BLOCK == 0 or k + 1 == decisions:
            blocks.append(spent / (BLOCK if (k + 1) % BLOCK == 0 else (k + 1) % BLOCK))
            spent = 0.0
    tables = agent.policy.tables
    held = tables.memory_bytes() if hasattr(tables, "memory_bytes") else 0
    return {"us": 1e6 * statistics.median(blocks), "plan_us": 1e6 * planning_total / decisions,
            "held": held}


def human_bytes(n: float) -> str:
    for unit in ("B", "KiB", "MiB", "GiB"):
        if n < 1024 or unit == "GiB":
            return f"{n:,.0f} {unit}" if unit == "B" else f"{n:,.1f} {unit}"
        n /= 1024
    return f"{n:,.1f} GiB"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--sizes", default="3,10,100,1000,10000",
                        help="object counts, the lab's 3 included (default: %(default)s)")
    parser.add_argument("--decisions", type=int, default=1500,
                        help="decisions timed per policy and size (default: %(default)s)")
    parser.add_argument("--policies", default="oql,flat,model-based")
    args = parser.parse_args()
    try:
        sizes = sorted({int(x) for x in args.sizes.split(",")})
    except ValueError:
        parser.error(f"--sizes: expected comma-separated integers, got {args.sizes!r}")
    if not sizes or sizes[0] < LAB_OBJECTS or args.decisions < 2:
        parser.error(f"--sizes start at {LAB_OBJECTS} (the lab) and --decisions is at least 2")
    policies = [p.strip() for p in args.policies.split(",") if p.strip()]

    rows: list[tuple[int, str, dict[str, float], int]] = []
    for n in sizes:
        t0 = time.perf_counter()
        scenario = world_of(n)
        print(f"N = {n:,}: {len(scenario.actions):,} actions (built in {time.perf_counter() - t0:.1f} s)",
              flush=True)
        for policy in policies:
            figures = timed_decisions(scenario, policy, args.decisions)
            rows.append((n, policy, figures, memory_bytes(scenario, policy)))
            print(f"  {policy}: {figures['us']:,.0f} µs per decision", flush=True)

    base = {p: (f, m) for n, p, f, m in rows if n == sizes[0]}
    print(f"\n{args.decisions:,} decisions per policy and size (half explore, half exploit); "
          f"select + learn, the world's time left out, median of blocks of {BLOCK}; "
          f"ratios to N = {sizes[0]}")
    print("| N | policy | µs per decision | ratio | planning µs per decision | memory built | ratio "
          "| table after |")
    print("|---:|---|---:|---:|---:|---:|---:|---:|")
    for n, policy, f, mem in rows:
        bf, bm = base[policy]
        name = "model-based (acting)" if policy == "model-based" else policy
        plan = f"{f['plan_us']:,.0f}" if policy == "model-based" else ""
        held = human_bytes(f["held"]) if f["held"] else ""
        print(f"| {n:,} | {name} | {f['us']:,.1f} | {f['us'] / bf['us']:.2f} | {plan} | "
              f"{human_bytes(mem)} | {mem / bm:.1f} | {held} |")


if __name__ == "__main__":
    main()
