"""``maggie train``: learn or plan in the simulator, and write the tables a robot starts from."""

from __future__ import annotations

import argparse
import time

from maggie_hw.cli.options import _add_scenario, _non_negative, add_force, refuse_to_overwrite
from maggie_hw.cli.worlds import _advance_in_robot_time, world_and_prior


def add_to(sub: argparse._SubParsersAction) -> None:
    tr = sub.add_parser(
        "train", help="learn or plan in the simulator and write the tables a robot starts from",
        description="Run the explore phase (--hours of robot time, default the personality's) of "
                    "one seed on the fast simulator and write what was learned: the Q-tables of "
                    "oql, flat or no-collateral, or model-based's latest plan (with --hours 0, the "
                    "plan of the prior's numbers alone). The file (.npz, no pickle, digest-checked) "
                    "starts 'maggie simulate --initial-tables', 'maggie run --initial-tables', maggied's "
                    "initial_tables and "
                    "'maggie console load' on this scenario or one that differs only in its numbers.")
    _add_scenario(tr)
    tr.add_argument("--prior", metavar="NAME|FILE",
                    help="what the learner is told of the world (default: the world itself)")
    tr.add_argument("--policy", choices=("oql", "flat", "no-collateral", "model-based"), default="oql",
                    help="(default: oql)")
    tr.add_argument("--hours", type=_non_negative, default=None,
                    help="robot hours of exploring (default: the personality's explore hours)")
    tr.add_argument("--seed", type=int, default=0, help="seed of the run (default: 0)")
    tr.add_argument("-o", "--output", required=True, metavar="FILE.npz", help="the tables file to write")
    add_force(tr, "the tables file")
    tr.add_argument("--quiet", action="store_true", help="no progress on stderr")
    tr.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from maggie_hw.loop.experiment import run_protocol
    from maggie_hw.runs.registry import policy_factory, save_policy
    from maggie_hw.sim.env import SimEnv
    from maggie_hw.ui.progress import RunProgress

    refuse_to_overwrite(args.output, args.force, "a tables file")
    world, prior = world_and_prior(args)
    told = prior or world               # checked against the world by the protocol
    hours = told.personality.explore.hours if args.hours is None else args.hours
    start = time.perf_counter()
    with RunProgress(hours * 3600.0, enabled=not args.quiet, label="robot-s") as progress:
        on_step = _advance_in_robot_time(progress, world, with_phase=False)
        result = run_protocol(world, policy_factory(args.policy), args.seed, SimEnv(world),
                              hours={"explore": hours, "exploit": 0.0}, on_step=on_step, prior=prior)
    assert result.agent is not None
    explore = result.phases["explore"]
    save_policy(result.agent.policy, told, args.output,
                extra={"trained": {"policy": args.policy, "world": world.name, "told": told.name,
                                   "hours": hours, "seed": args.seed, "secure_fraction":
                                   explore.secure_fraction if explore.decisions else None}})
    secure = f", {100 * explore.secure_fraction:.1f} % secure" if explore.decisions else ""
    told_note = "" if prior is None else f" (told {told.name})"
    print(f"maggie train: {args.policy} on {world.name}{told_note}, {hours:g} robot-hours explored "
          f"in {time.perf_counter() - start:.2f} s"
          + f" ({explore.decisions} decisions{secure}); wrote {args.output}")
    return 0

