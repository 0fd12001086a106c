"""Sim to robot, in the fast simulator: a world the learner does not know, against its prior.

The world is ``lab_field`` (the lab with its battery draining 1.5 times faster, 8-minute CDs,
a 90 s dance, calm growing 1.5 times faster); every learner is told the lab (``lab.toml``).
Per robot-hour of the protocol (6 h explore, then 6 h exploit), the secure fraction of:

  oql from scratch          the paper's learner, as it starts on a robot
  oql from the prior        started from tables trained on the prior (``maggie train``)
  model-based, prior lab    told the lab's numbers, measuring the world's
  MaskablePPO, trained on the prior   sb3-contrib's MaskablePPO trained 100,000 decisions in
                            the simulator of the lab (bench/ppo.py), then acting on the world it
                            was not trained on, never learning there (with the rl extra only)
  fixed plan, world's numbers   the reference, the best fixed policy found: of 4 plans made from
                            the world's true numbers with four times the shipped budget (as
                            bench/best_fixed.py makes them), the one that held most over 10
                            runs of 12 h on seeds of its own; never changed, never exploring;
                            on the simulator only

Each learner runs twice per seed: on the fast simulator, and over the full CAN stack — the
robot's drivers, object machines and skills against the emulated boards on a virtual bus,
both stepped in lockstep on one discrete-event clock (``maggie run --lockstep``), so that
model-based's planning never keeps the world waiting and the run is the same every time.
Each step's secure time is counted in the hour the step started — the world's own (over CAN:
the emulated world's, what its levels truly were, not what the boards read). Mean ± 95 % CI over the
seeds; the last column pools hours 2-12 (each seed's mean over them, then the CI over
seeds), the span the learners are held to against the fixed plan. ``--plot`` draws the
curves; ``--jobs`` runs seeds in parallel (the results do not depend on it).

    python bench/sim_to_robot.py [--seeds 10] [--world lab_field] [--prior lab] [--stack sim,can]
                                 [--jobs 2] [--plot FILE.png]
"""

from __future__ import annotations

import argparse
import contextlib
import importlib.util
import multiprocessing
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
from best_fixed import strong

from maggie_hw.assembly.session import robot_on_bus
from maggie_hw.assembly.virtual import open_virtual_lab
from maggie_hw.clock import ManualClock
from maggie_hw.decision.model_based import ModelBasedPolicy, Plan, load_plan, save_plan
from maggie_hw.decision.observation import Experience
from maggie_hw.decision.policies import Policy
from maggie_hw.loop.experiment import PolicyFactory, run_protocol
from maggie_hw.loop.stats import mean_ci95
from maggie_hw.planning.planner import SimPlanner, planned_over, try_plan
from maggie_hw.runs.many import simulate
from maggie_hw.runs.registry import policy_factory, save_policy
from maggie_hw.scenario import load_scenario
from maggie_hw.scenario.model import Scenario
from maggie_hw.sim.env import SimEnv
from maggie_hw.ui.tables import plus_minus
from maggie_hw.vocabulary import PhaseMetrics

HOURS = 12


class FixedPlanner:
    """A planner that keeps the plan it was given: the fixed plan's runs never replan."""

    def __init__(self, world: Scenario) -> None:
        self.planned_objects, self.planned_actions = planned_over(world)

    def observe(self, record: Experience) -> None:
        """What the world shows changes nothing of this plan."""

    def plan(self, previous: Plan | None) -> Plan:
        assert previous is not None
        return previous

    def state(self) -> dict[str, Any]:
        return {}

    def restore(self, state: dict[str, Any]) -> None:
        """Nothing to know."""


def fixed_policy(path: Path) -> PolicyFactory:
    """``model-based``'s acting on the plan in ``path`` that never changes, not exploring."""
    def factory(world: Scenario, seed: np.random.SeedSequence) -> Policy:
        mb = replace(world.personality.model_based, explore_tries=0)
        told = replace(world, personality=replace(world.personality, model_based=mb))
        planner = FixedPlanner(told)
        plan = load_plan(world, planner.planned_actions, path)[0]
        return ModelBasedPolicy(told, planner, np.random.default_rng(seed), plan=plan)
    return factory


def fixed_plan(world: Scenario, path: Path, restarts: int = 4, runs: int = 10) -> None:
    """The reference plan, written where ``model-based`` can start from it: of ``restarts``
    plans made from ``world``'s true numbers with four times the shipped budget (as
    ``bench/best_fixed.py``), the one that holds the most secure time over ``runs`` runs of
    12 h on seeds of its own (not the benchmark's)."""
    planning = strong(world)
    picks = [np.random.SeedSequence([1000, k]) for k in range(runs)]
    best: tuple[float, Plan] | None = None
    for k in range(restarts):
        planner = SimPlanner(planning, np.random.SeedSequence([21, k]))
        plan = planner.values_for(planner.planning_world(planning))[0]
        held = try_plan(planning, planner.abstraction, plan, HOURS, picks)
        if best is None or held > best[0]:
            best = (held, plan)
    assert best is not None
    save_plan(best[1], world, planned_over(world)[1], path)


def per_hour(job: tuple) -> list[float]:
    """Secure fraction per robot-hour of one run, on the simulator or over the CAN stack."""
    world_name, prior_name, stack, policy, seed, initial = job
    world, prior = load_scenario(world_name), load_scenario(prior_name)
    secure = np.zeros(HOURS)
    length = np.zeros(HOURS)

    truth = None                     # over CAN: the emulated world's own metrics, not the robot's

    def on_step(step) -> None:
        nonlocal last
        h = int(step.before.time_s // 3600)
        if truth is not None:
            now = truth()
            gained, last = now.secure_s - last.secure_s, now
        else:
            gained = step.info["secure_s"]
        if h < HOURS:
            secure[h] += gained
            length[h] += step.info["duration_s"]

    last = PhaseMetrics()
    if policy == "fixed":
        run_protocol(world, fixed_policy(initial), seed, SimEnv(world), on_step=on_step)
    elif policy == "ppo":
        from ppo import ppo_policy
        run_protocol(world, ppo_policy(initial), seed, SimEnv(world), on_step=on_step)
    elif stack == "sim":
        simulate(world, policy, seed, prior=prior, on_step=on_step, initial_tables=initial)
    else:
        clock = ManualClock(scale=1000.0)
        with contextlib.ExitStack() as es:
            lab = es.enter_context(open_virtual_lab(world, clock, seed))
            env = es.enter_context(robot_on_bus(world, lab.robot_bus, clock))
            truth = lab.hardware.truth
            last = truth()
            run_protocol(world, policy_factory(policy, initial), seed, env, prior=prior, on_step=on_step)
    return list(secure / np.maximum(length, 1e-9))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seeds", type=int, default=10)
    p.add_argument("--world", default="lab_field")
    p.add_argument("--prior", default="lab")
    p.add_argument("--stack", default="sim,can", help="sim, can or both (default: sim,can)")
    p.add_argument("--jobs", type=int, default=1, help="processes (default: 1)")
    p.add_argument("--plot", metavar="FILE.png")
    p.add_argument("--ppo-steps", type=int, default=100_000,
                   help="decisions MaskablePPO trains on the prior (0: no PPO row; needs the rl extra)")
    a = p.parse_args()
    stacks = a.stack.split(",")
    world, prior = load_scenario(a.world), load_scenario(a.prior)
    start = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        trained = Path(tmp) / "oql-prior.npz"
        # tables trained on the prior, by the simulator, on a seed the runs below do not use
        result = run_protocol(prior, policy_factory("oql"), 10_000, SimEnv(prior),
                              hours={"explore": prior.personality.explore.hours, "exploit": 0.0})
        assert result.agent is not None
        save_policy(result.agent.policy, prior, trained)
        planned = Path(tmp) / "fixed.npz"
        fixed_plan(world, planned)
        learners = {"oql from scratch": ("oql", None), "oql from the prior": ("oql", trained),
                    f"model-based, prior {prior.name}": ("model-based", None)}
        rows: dict[str, list[list[float]]] = {}
        jobs = {(f"{name}, {stack}" if len(stacks) > 1 else name): [
            (a.world, a.prior, stack, policy, s, initial) for s in range(a.seeds)]
            for stack in stacks for name, (policy, initial) in learners.items()}
        jobs[f"fixed plan, {world.name}'s numbers" + (", sim" if len(stacks) > 1 else "")] = [
            (a.world, a.world, "sim", "fixed", s, planned) for s in range(a.seeds)]
        if a.ppo_steps and importlib.util.find_spec("sb3_contrib") is not None:
            from ppo import train
            ppo = Path(tmp) / "ppo.zip"
            done = train(prior, a.ppo_steps, 10_000, ppo)
            print(f"  MaskablePPO trained on {prior.name}: {done['steps']:.0f} decisions, "
                  f"{done['robot_h']:.0f} robot-hours, {done['wall_s']:.0f} s", flush=True)
            jobs[f"MaskablePPO trained on {prior.name}" + (", sim" if len(stacks) > 1 else "")] = [
                (a.world, a.prior, "sim", "ppo", s, ppo) for s in range(a.seeds)]
        # spawn: fresh interpreters (a fork of a process that trained PPO inherits PyTorch's
        # threads and hangs in its first operation)
        with ProcessPoolExecutor(a.jobs, mp_context=multiprocessing.get_context("spawn")) as pool:
            for name, runs in jobs.items():
                rows[name] = list(pool.map(per_hour, runs))
                print(f"  {name}: done ({time.perf_counter() - start:.0f} s)", file=sys.stderr,
                      flush=True)
    print(f"sim_to_robot: world {world.name}, learners told {prior.name}, {a.seeds} seeds; "
          "secure area % per robot-hour (hours 1-6 explore, 7-12 exploit)")
    print("| learner | " + " | ".join(f"h{h + 1}" for h in range(HOURS)) + f" | h2-{HOURS} |")
    print("|---|" + "---:|" * (HOURS + 1))
    summary: dict[str, list[tuple[float, float]]] = {}
    for name, runs in rows.items():
        cols = [mean_ci95([r[h] for r in runs]) for h in range(HOURS)]
        summary[name] = cols
        pooled = mean_ci95([float(np.mean(r[1:])) for r in runs])
        cells = [plus_minus(m, ci, 100.0, 1) for m, ci in [*cols, pooled]]
        print(f"| {name} | " + " | ".join(cells) + " |")
    if a.plot:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(11, 4.5))
        hours = np.arange(1, HOURS + 1)
        for name, cols in summary.items():
            m = np.array([c[0] for c in cols]) * 100
            ci = np.nan_to_num(np.array([c[1] for c in cols])) * 100
            ax.plot(hours, m, marker="o", label=name)
            ax.fill_between(hours, m - ci, m + ci, alpha=0.15)
        ax.axvline(6.5, color="grey", linestyle=":", label="explore | exploit")
        ax.set_xlabel("robot hour")
        ax.set_ylabel("secure area in that hour (%)")
        ax.set_title(f"world {world.name}, learners told {prior.name}, {a.seeds} seeds (95 % CI)")
        ax.legend(loc="center left", bbox_to_anchor=(1.01, 0.5), fontsize=9)
        ax.grid(alpha=0.3)
        fig.tight_layout()
        fig.savefig(a.plot, dpi=100, bbox_inches="tight")
        print(f"plot: {a.plot}")


if __name__ == "__main__":
    main()
