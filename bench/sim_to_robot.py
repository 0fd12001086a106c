"""Sim to robot, in the fast simulator: a world the learner does not know, against its prior.

The world is ``lab_field`` (the lab with its battery draining 1.5 times faster, 8-minute CDs,
a 90 s dance, calm growing 1.5 times faster); every learner is told the lab (``lab.toml``).
Per robot-hour of the protocol (6 h explore, then 6 h exploit), the secure fraction of:

  oql from scratch          the paper's learner, as it starts on a robot
  oql from the prior        started from tables trained on the prior (``maggie train``)
  model-based, prior lab    told the lab's numbers, measuring the world's

Each learner runs twice per seed: on the fast simulator, and over the full CAN stack — the
robot's drivers, object machines and skills against the emulated boards on a virtual bus,
both stepped in lockstep on one discrete-event clock (``maggie run --lockstep``), so that
model-based's planning never keeps the world waiting and the run is the same every time.
Each step's secure time is counted in the hour the step started. Mean ± 95 % CI over the
seeds; ``--plot`` draws the curves; ``--jobs`` runs seeds in parallel (the results do not
depend on it).

    python bench/sim_to_robot.py [--seeds 10] [--world lab_field] [--prior lab] [--stack sim,can]
                                 [--jobs 2] [--plot FILE.png]
"""

from __future__ import annotations

import argparse
import contextlib
import math
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from maggie_hw.clock import ManualClock
from maggie_hw.lab.session import robot_on_bus
from maggie_hw.lab.virtual import open_virtual_lab
from maggie_hw.loop.protocol import run_protocol
from maggie_hw.loop.stats import mean_ci95
from maggie_hw.planning.policies import policy_factory, save_policy, simulate
from maggie_hw.scenario import load_scenario
from maggie_hw.sim.env import SimEnv

HOURS = 12


def per_hour(job: tuple) -> list[float]:
    """Secure fraction per robot-hour of one run, on the simulator or over the CAN stack."""
    world_name, prior_name, stack, policy, seed, initial = job
    world, prior = load_scenario(world_name), load_scenario(prior_name)
    secure = np.zeros(HOURS)
    length = np.zeros(HOURS)

    def on_step(step) -> None:
        h = int(step.before.time_s // 3600)
        if h < HOURS:
            secure[h] += step.info["secure_s"]
            length[h] += step.info["duration_s"]

    if stack == "sim":
        simulate(world, policy, seed, prior=prior, on_step=on_step, initial_tables=initial)
    else:
        clock = ManualClock(scale=1000.0)
        with contextlib.ExitStack() as es:
            lab = es.enter_context(open_virtual_lab(world, clock, seed))
            env = es.enter_context(robot_on_bus(world, lab.robot_bus, clock))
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
        learners = {"oql from scratch": ("oql", None), "oql from the prior": ("oql", trained),
                    f"model-based, prior {prior.name}": ("model-based", None)}
        rows: dict[str, list[list[float]]] = {}
        jobs = {(f"{name}, {stack}" if len(stacks) > 1 else name): [
            (a.world, a.prior, stack, policy, s, initial) for s in range(a.seeds)]
            for stack in stacks for name, (policy, initial) in learners.items()}
        with ProcessPoolExecutor(a.jobs) as pool:
            for name, runs in jobs.items():
                rows[name] = list(pool.map(per_hour, runs))
                print(f"  {name}: done ({time.perf_counter() - start:.0f} s)", flush=True)
    print(f"\nsim_to_robot: world {world.name}, learners told {prior.name}, {a.seeds} seeds; "
          "secure area % per robot-hour (hours 1-6 explore, 7-12 exploit)")
    print("| learner | " + " | ".join(f"h{h + 1}" for h in range(HOURS)) + " |")
    print("|---|" + "---:|" * HOURS)
    summary: dict[str, list[tuple[float, float]]] = {}
    for name, runs in rows.items():
        cols = [mean_ci95([r[h] for r in runs]) for h in range(HOURS)]
        summary[name] = cols
        cells = [f"{100 * m:.1f}" + ("" if math.isnan(ci) else f" ± {100 * ci:.1f}") for m, ci in cols]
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
