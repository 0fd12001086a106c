"""Do the robot stack over CAN and the fast simulator agree? Secure-area time, same seeds.

    python bench/agreement.py [--seeds N] [--hours H] [--time-scale S] [--policy P]
    python bench/agreement.py --manual [--seeds N] [--hours H] [--policy P]

Runs ``maggie run`` (drivers, machines, skills, emulated boards on a virtual bus, time-scaled)
and ``maggie simulate`` on the same scenario, policy and seeds, and compares the secure-area
fraction per phase: means with 95 % CIs over seeds, the difference and Welch's t. The runs
are not expected to be step-for-step identical (the CAN path has real latency, so decision
points shift by milliseconds of wall time); they should agree within sampling error.

With ``--manual`` the CAN stack runs on the manual clock (one discrete-event schedule, no
threads): then the two runs of a seed should be the same robot, step for step; it prints
how far apart they are.
"""

from __future__ import annotations

import argparse
import math
import time

from maggie_hw.assembly.session import run_on_virtual_lab
from maggie_hw.clock import ManualClock
from maggie_hw.loop.stats import mean_ci95
from maggie_hw.runs.many import simulate
from maggie_hw.scenario import load_scenario


def welch(a: list[float], b: list[float]) -> float:
    ma, mb = sum(a) / len(a), sum(b) / len(b)
    va = sum((x - ma) ** 2 for x in a) / (len(a) - 1)
    vb = sum((x - mb) ** 2 for x in b) / (len(b) - 1)
    return (ma - mb) / math.sqrt(va / len(a) + vb / len(b))


def compare(seeds: int, hours: float, scale: float, policy: str = "oql") -> dict:
    scenario = load_scenario("lab")
    h = {"explore": hours, "exploit": hours}
    sim = [simulate(scenario, policy, s, hours=h) for s in range(seeds)]
    lag: list[float] = []

    def on_step(step) -> None:
        if step.status == "succeeded":
            spec = scenario.actions[step.decision.action]
            if spec.until is None:                     # fixed-duration skills only
                lag.append(step.after.time_s - step.before.time_s - spec.duration_s)

    t0 = time.perf_counter()
    hil = [run_on_virtual_lab(scenario, policy, s, h, scale, on_step=on_step) for s in range(seeds)]
    wall = time.perf_counter() - t0
    out = {"wall_s": wall, "lag_s": sum(lag) / len(lag), "lag_n": len(lag)}
    for phase in ("explore", "exploit"):
        a = [r.phases[phase].secure_fraction for r in hil]
        b = [r.phases[phase].secure_fraction for r in sim]
        out[phase] = {"can": mean_ci95(a), "sim": mean_ci95(b), "t": welch(a, b)}
    return out


def manual(seeds: int, hours: float, policy: str) -> None:
    scenario = load_scenario("lab")
    h = {"explore": hours, "exploit": hours}
    print(f"agreement on the manual clock: {policy}, {seeds} seeds, {hours:g} h + {hours:g} h")
    for seed in range(seeds):
        a, b = [], []
        sim = simulate(scenario, policy, seed, hours=h, on_step=a.append)
        t0 = time.perf_counter()
        can = run_on_virtual_lab(scenario, policy, seed, h, ManualClock(scale=100.0), on_step=b.append)
        wall = time.perf_counter() - t0
        same = len(a) == len(b) and all(
            (x.decision.action, x.status, x.after.states) == (y.decision.action, y.status, y.after.states)
            for x, y in zip(a, b))
        dt = max(abs(x.after.time_s - y.after.time_s) for x, y in zip(a, b))
        parts = []
        for phase in h:
            p, q = sim.phases[phase], can.phases[phase]
            parts.append(f"{phase} dWb {q.wellbeing_mean - p.wellbeing_mean:+.1e} "
                         f"dsecure {q.secure_fraction - p.secure_fraction:+.1e}")
        print(f"  seed {seed}: {len(b)} steps over CAN, {len(a)} simulated, "
              f"{'the same actions, outcomes and states' if same else 'DIFFERENT'}; "
              f"step ends within {dt:.0e} s; " + "; ".join(parts) + f" ({wall:.1f} s wall)")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seeds", type=int, default=8)
    p.add_argument("--hours", type=float, default=2.0, help="robot hours of each phase")
    p.add_argument("--time-scale", type=float, default=1000.0)
    p.add_argument("--policy", default="oql")
    p.add_argument("--manual", action="store_true",
                   help="the CAN stack on the manual clock: a step-for-step comparison")
    a = p.parse_args()
    if a.manual:
        manual(a.seeds, a.hours, a.policy)
        return
    print(f"agreement: {a.policy}, {a.seeds} seeds, {a.hours:g} h + {a.hours:g} h, time scale "
          f"{a.time_scale:g}: running...", flush=True)
    out = compare(a.seeds, a.hours, a.time_scale, a.policy)
    print(f"agreement: {a.policy}, {a.seeds} seeds, {a.hours:g} h + {a.hours:g} h, CAN stack at "
          f"time scale {a.time_scale:g} ({out['wall_s']:.0f} s wall)")
    for phase in ("explore", "exploit"):
        r = out[phase]
        (mc, cc), (ms, cs) = r["can"], r["sim"]
        print(f"  {phase}: secure area {100 * mc:.1f} ± {100 * cc:.1f} % over CAN, "
              f"{100 * ms:.1f} ± {100 * cs:.1f} % simulated; difference {100 * (mc - ms):+.1f} points, "
              f"Welch t = {r['t']:+.2f}")
    print(f"  over CAN a fixed-duration skill ends {out['lag_s']:.2f} robot-s after its nominal "
          f"duration on average ({out['lag_n']} skills): {1e3 * out['lag_s'] / a.time_scale:.2f} ms "
          f"of wall time for the decision, the update and the frames' round trip")


if __name__ == "__main__":
    main()
