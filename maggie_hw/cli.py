"""``maggie``: the command line of maggie-hw.

Sub-commands: ``simulate`` (the paper's experiment on the fast simulated lab) and
``scenario`` (check and describe a scenario file). Errors of maggie-hw are printed as one
line on stderr with exit status 2; progress goes to stderr, results to stdout.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from typing import Sequence

from maggie_hw import __version__
from maggie_hw.errors import MaggieError
from maggie_hw.decision.policies import POLICIES


def _add_scenario(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scenario", default="lab", metavar="NAME|FILE",
                   help="bundled scenario name or path to a scenario TOML file (default: lab)")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="maggie",
        description="Maggie's motivated decision system: learn, by Object Q-Learning, which skill "
                    "keeps the robot's wellbeing high.")
    parser.add_argument("--version", action="version", version=f"maggie-hw {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    sim = sub.add_parser(
        "simulate", help="run the explore/exploit experiment on the fast simulated lab",
        description="Run the paper's protocol (explore, then exploit; Q-tables carry over) on the "
                    "simulated lab for several seeds and print a Table-3-style summary per phase: "
                    "time-weighted mean wellbeing and time in the secure area (mean ± 95 %% CI over "
                    "seeds), depletions and decisions per run.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    _add_scenario(sim)
    sim.add_argument("--policy", choices=POLICIES, default="oql",
                     help="oql: Object Q-Learning; flat: Q-learning over the full product state; "
                          "no-collateral: OQL without eq 11's sum; random: uniform over feasible actions")
    sim.add_argument("--compare", action="store_true", help="run all four policies on the same seeds")
    sim.add_argument("--seeds", type=_positive_int, default=10, help="number of runs (seeds) per policy")
    sim.add_argument("--first-seed", type=int, default=0, help="seed of the first run")
    sim.add_argument("--explore-hours", type=_non_negative, default=None,
                     help="robot hours of the explore phase (default: the scenario's personality)")
    sim.add_argument("--exploit-hours", type=_non_negative, default=None,
                     help="robot hours of the exploit phase (default: the scenario's personality)")
    sim.add_argument("--json", action="store_true", help="print exactly one JSON object on stdout")
    sim.add_argument("--quiet", action="store_true", help="no progress on stderr")
    sim.set_defaults(func=cmd_simulate)

    sc = sub.add_parser("scenario", help="validate a scenario file and describe it",
                        description="Load and validate a scenario; print its objects, states and "
                                    "actions. Exit status 2 with the file, key and line on error.")
    sc.add_argument("file", nargs="?", default="lab", metavar="NAME|FILE")
    sc.set_defaults(func=cmd_scenario)
    return parser


def _positive_int(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a whole number >= 1, got {text}")
    return value


def _non_negative(text: str) -> float:
    value = float(text)
    if not value >= 0:
        raise argparse.ArgumentTypeError(f"expected a number >= 0, got {text}")
    return value


def cmd_simulate(args: argparse.Namespace) -> int:
    from maggie_hw.scenario import load_scenario
    from maggie_hw.sim.compare import report, run_many
    from maggie_hw.ui.progress import RunProgress
    from maggie_hw.ui.tables import print_phase_table

    scenario = load_scenario(args.scenario)
    policies = list(POLICIES) if args.compare else [args.policy]
    seeds = list(range(args.first_seed, args.first_seed + args.seeds))
    hours = {k: v for k, v in (("explore", args.explore_hours), ("exploit", args.exploit_hours))
             if v is not None}
    start = time.perf_counter()
    with RunProgress(len(policies) * len(seeds), enabled=not args.quiet) as progress:
        results = run_many(scenario, policies, seeds, hours=hours or None,
                           progress=lambda policy, seed: progress.advance(f"{policy} seed {seed}"))
    wall = time.perf_counter() - start
    out = report(scenario, results)
    if args.json:
        json.dump(out, sys.stdout)
        sys.stdout.write("\n")
    else:
        robot_h = sum(ph["hours"] for r in out["results"] for ph in r["phases"].values()) * len(seeds)
        print_phase_table(out, title=f"scenario {scenario.name}: {len(seeds)} seeds per policy, "
                                     f"{robot_h:,.0f} robot-hours in {wall:.1f} s")
    return 0


def cmd_scenario(args: argparse.Namespace) -> int:
    from maggie_hw.scenario import load_scenario

    s = load_scenario(args.file)
    print(f"scenario {s.name}: {s.description}  (digest {s.digest[:12]})")
    for o in s.objects:
        print(f"  object {o.name}: states {', '.join(o.states)} (starts {o.states[o.initial]})")
        for g in o.actions:
            a = s.actions[g]
            print(f"    action {a.name}: from {', '.join(o.states[x] for x in sorted(a.from_states))}, "
                  f"{a.duration_s:g} s")
    print("  drives: " + ", ".join(f"{d.name} -> {s.motivations[d.motivation]}" for d in s.drives))
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except MaggieError as exc:
        print(f"maggie: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("maggie: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
