"""``maggie simulate``: the paper's experiment on the fast simulated lab."""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from maggie_hw.cli.options import (
    _add_phases_and_output,
    _add_scenario,
    _hours_list,
    _phase_hours,
    _policy_list,
    _positive_int,
    show,
)
from maggie_hw.cli.worlds import _check_initial_tables, _StepRecorder, world_and_prior
from maggie_hw.decision.policies import ALL_POLICIES
from maggie_hw.errors import ConfigError


def add_to(sub: argparse._SubParsersAction) -> None:
    sim = sub.add_parser(
        "simulate", help="run the explore/exploit experiment on the fast simulated lab",
        description="Run the paper's protocol (explore, then exploit; what was learned carries "
                    "over) on the simulated lab for several seeds and print a Table-3-style summary "
                    "per phase: time-weighted mean wellbeing and time in the secure area (mean ± "
                    "95 % CI over seeds), depletions and decisions per run. With --curve, the "
                    "exploit phase's secure time after each of several lengths of exploring.")
    _add_scenario(sim)
    sim.add_argument("--policy", type=_policy_list, default=None, metavar="POLICY[,POLICY...]",
                     help="oql: Object Q-Learning (the paper's); flat: Q-learning over the full product "
                          "state; no-collateral: OQL without eq 11's sum; random: uniform over feasible "
                          "actions; model-based: learn the world's numbers, plan in the simulator "
                          "(not the paper's; see the README); several, comma-separated (default: oql)")
    sim.add_argument("--compare", action="store_true", help="run every policy on the same seeds")
    sim.add_argument("--prior", metavar="NAME|FILE",
                     help="what the learner is told of the world: a scenario with the world's "
                          "structure and other numbers (default: the world itself)")
    sim.add_argument("--seeds", type=_positive_int, default=10,
                     help="number of runs (seeds) per policy (default: 10)")
    sim.add_argument("--first-seed", type=int, default=0, help="seed of the first run (default: 0)")
    sim.add_argument("--jobs", type=_positive_int, default=1,
                     help="processes to run the seeds in (default: 1; the results do not depend on it)")
    sim.add_argument("--curve", action="store_true",
                     help="learning curves: the exploit phase's secure time after exploring each of "
                          "--curve-hours")
    sim.add_argument("--curve-hours", type=_hours_list, default=[0.5, 1, 2, 3, 6, 24, 96],
                     metavar="H,H,...", help="explore lengths of --curve (default: 0.5,1,2,3,6,24,96)")
    sim.add_argument("--plot", metavar="FILE.png", help="with --curve: draw the curves to this PNG")
    sim.add_argument("--initial-tables", metavar="FILE.npz",
                     help="start every run from these tables (from 'maggie train'; made for this "
                          "scenario or one that differs only in its numbers)")
    sim.add_argument("--decision-log", metavar="FILE",
                     help="write every step to this SQLite decision log (one policy, one seed), "
                          "as maggied does: for 'maggie report', 'plot' and 'calibrate'")
    _add_phases_and_output(sim)
    sim.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from maggie_hw.loop.summary import report
    from maggie_hw.runs.many import all_tasks, run_all, task_work
    from maggie_hw.ui.progress import RunProgress
    from maggie_hw.ui.tables import print_phase_table

    world, prior = world_and_prior(args)
    if args.compare and args.policy is not None:
        raise ConfigError("--compare runs every policy: give --compare or --policy, not both")
    policies = list(ALL_POLICIES) if args.compare else args.policy or ["oql"]
    seeds = list(range(args.first_seed, args.first_seed + args.seeds))
    hours = _phase_hours(args)
    if args.plot and not args.curve:
        raise ConfigError("--plot draws learning curves: give --curve too")
    if args.initial_tables:
        _check_initial_tables(args.initial_tables, prior or world, policies)
    start = time.perf_counter()
    if args.curve:
        if args.decision_log:
            raise ConfigError("--decision-log records one run: not with --curve")
        return _simulate_curve(args, world, prior, policies, seeds, hours, start)
    if args.decision_log:
        results = _simulate_logged(args.decision_log, world, prior, policies, seeds, hours,
                                   args.initial_tables)
    else:
        work = sum(task_work(t) for t in all_tasks(world, policies, seeds, hours, prior))
        with RunProgress(work, enabled=not args.quiet, label="weighted robot-h") as progress:
            results = run_all(world, policies, seeds, hours=hours, prior=prior, jobs=args.jobs,
                              progress=lambda policy, seed, w: progress.advance(f"{policy} seed {seed}", w),
                              initial_tables=args.initial_tables)
    wall = time.perf_counter() - start
    out = report(world, results)
    if prior is not None:
        out["prior"] = prior.name

    def table() -> None:
        robot_h = sum(ph["hours"] for r in out["results"] for ph in r["phases"].values()) * len(seeds)
        told = "" if prior is None else f" (the learner told {prior.name})"
        print_phase_table(out, title=f"scenario {world.name}{told}: {len(seeds)} seeds per policy, "
                                     f"{robot_h:,.0f} robot-hours in {wall:.1f} s")
    return show(out, args.json, table)


def _simulate_logged(path: str, world, prior, policies, seeds, hours, initial_tables):
    """One run, every step in a decision log."""
    from maggie_hw.runs.many import simulate

    if len(policies) != 1 or len(seeds) != 1:
        raise ConfigError(f"--decision-log records one run: give one --policy and --seeds 1 "
                          f"(got {len(policies)} policies x {len(seeds)} seeds)")
    with _StepRecorder(path, world, policies[0]) as recorder:
        result = simulate(world, policies[0], seeds[0], hours=hours, prior=prior,
                          on_step=recorder.record, initial_tables=initial_tables)
    return {policies[0]: [result]}


def _simulate_curve(args: argparse.Namespace, world, prior, policies, seeds, hours, start) -> int:

    from maggie_hw.runs.many import curve_tasks, learning_curve, task_work
    from maggie_hw.ui.curves import plot_curves, print_curve_table
    from maggie_hw.ui.progress import RunProgress

    if hours and "explore" in hours and args.explore_hours is not None:
        raise ConfigError("--curve sets the explore hours itself (--curve-hours); give --exploit-hours only")
    exploit = (hours or {}).get("exploit")
    work = sum(task_work(t) for t in curve_tasks(world, policies, seeds, args.curve_hours, exploit, prior))
    with RunProgress(work, enabled=not args.quiet, label="weighted robot-h") as progress:
        out = learning_curve(world, policies, seeds, args.curve_hours, exploit, prior, args.jobs,
                             progress=lambda policy, seed, w: progress.advance(f"{policy} seed {seed}", w),
                             initial_tables=args.initial_tables)
    wall = time.perf_counter() - start
    if args.plot:
        out["plot"] = str(plot_curves(out, Path(args.plot)))

    def table() -> None:
        told = "" if prior is None else f" (the learner told {prior.name})"
        print_curve_table(out, f"scenario {world.name}{told}: secure area % in the "
                               f"{out['exploit_hours']:g} h exploit phase after exploring H hours, "
                               f"{len(seeds)} seeds ({wall:.0f} s)")
        if args.plot:
            print(f"plot: {out['plot']}")
    return show(out, args.json, table)

