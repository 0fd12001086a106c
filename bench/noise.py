"""Noise and spread: the learners in the lab when its battery reading jitters and its skills
vary.

The world is the default lab with two imperfections crossed:

  reading noise sigma   the battery board reports the level through a gauge: a new reading
                        every second, the truth plus N(0, sigma) points, clipped to 0..100 as
                        a fuel gauge's is (sigma = 0: the lab's exact reading)
  duration spread       every skill's timed part x a factor of mean 1 and this coefficient of
                        variation (lognormal)

Every learner is told the lab (``lab.toml``: exact, no spread): it learns the rest. The table
is the exploit phase's time in the secure area (Table 3's, 6 h after 6 h of exploring), mean
± 95 % CI over the seeds, with the depletions per run where there are any.

    python bench/noise.py [--seeds 10] [--sigmas 0,0.1,0.5,2] [--spreads 0,0.2]
                          [--policies oql,model-based] [--jobs 2]
"""

from __future__ import annotations

import argparse
import sys
import time
from typing import Any

from maggie_hw.loop.summary import summarise
from maggie_hw.runs.many import run_all
from maggie_hw.scenario import load_scenario
from maggie_hw.scenario.model import Scenario
from maggie_hw.ui.tables import within


def noisy_lab(sigma: float, spread: float) -> Scenario:
    """The lab with a gauge of noise ``sigma`` (none at 0) and every skill's length spread."""
    lab = load_scenario("lab")
    overrides: dict[str, Any] = {}
    if sigma > 0:
        overrides["levels"] = {"battery": {"reading": {"noise": sigma, "period_s": 1.0}}}
    if spread > 0:
        overrides["objects"] = {o.name: {"actions": {lab.actions[a].name: {"variation": {"spread": spread}}
                                                     for a in o.actions}} for o in lab.objects}
    return load_scenario("lab", overrides=overrides)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seeds", type=int, default=10)
    p.add_argument("--sigmas", default="0,0.1,0.5,2")
    p.add_argument("--spreads", default="0,0.2")
    p.add_argument("--policies", default="oql,model-based")
    p.add_argument("--jobs", type=int, default=2)
    a = p.parse_args()
    sigmas = [float(x) for x in a.sigmas.split(",")]
    spreads = [float(x) for x in a.spreads.split(",")]
    policies = a.policies.split(",")
    lab = load_scenario("lab")
    start = time.perf_counter()
    cells: dict[tuple[float, float], dict[str, dict[str, Any]]] = {}
    for spread in spreads:
        for sigma in sigmas:
            runs = run_all(noisy_lab(sigma, spread), policies, range(a.seeds), prior=lab, jobs=a.jobs)
            cells[(sigma, spread)] = {pol: summarise(r)["exploit"] for pol, r in runs.items()}
            print(f"  sigma {sigma:g}, spread {spread:g}: done ({time.perf_counter() - start:.0f} s)",
                  file=sys.stderr, flush=True)
    print(f"noise: the lab with a noisy battery reading and skills that vary, learners told the lab; "
          f"exploit secure area %, {a.seeds} seeds ({time.perf_counter() - start:.0f} s)")
    print("| spread | policy | " + " | ".join(f"sigma {s:g}" for s in sigmas) + " |")
    print("|---|---|" + "---:|" * len(sigmas))
    for spread in spreads:
        for pol in policies:
            row = []
            for sigma in sigmas:
                m = cells[(sigma, spread)][pol]
                cell = within(m["secure_fraction"], m["secure_fraction_interval"], 100.0)
                if m["depletions"] > 0:
                    cell += f" ({m['depletions']:.2f} dep.)"
                row.append(cell)
            print(f"| {spread:g} | {pol} | " + " | ".join(row) + " |")


if __name__ == "__main__":
    main()
