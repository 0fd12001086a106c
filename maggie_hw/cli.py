"""``maggie``: the command line of maggie-hw.

Sub-commands: ``simulate`` (the paper's experiment on the fast simulated lab), ``run``
(the same experiment through the whole robot stack on a CAN bus), ``hardware-sim`` (the
lab's emulated boards, as their own process), ``report``, ``plot`` and ``console`` (for
maggied), ``diagrams`` and ``scenario`` (check a scenario file). Errors of maggie-hw are
printed as one line on stderr with exit status 2; progress goes to stderr, results to stdout.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import shtab

from maggie_hw import __version__
from maggie_hw.decision.policies import ALL_POLICIES, MODEL_BASED
from maggie_hw.errors import ConfigError, MaggieError
from maggie_hw.ui.json_out import print_json

if TYPE_CHECKING:
    from maggie_hw.planning.estimate import Estimate
    from maggie_hw.scenario import Scenario


def _add_scenario(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scenario", default="lab", metavar="NAME|FILE",
                   help="bundled scenario name or path to a scenario TOML file (default: lab)")


def _add_phases_and_output(p: argparse.ArgumentParser) -> None:
    """The options ``simulate`` and ``run`` share: phase lengths, JSON, progress."""
    p.add_argument("--hours", type=_non_negative, default=None,
                   help="robot hours of each phase (sets both of the next two)")
    p.add_argument("--explore-hours", type=_non_negative, default=None,
                   help="robot hours of the explore phase (default: the scenario's personality)")
    p.add_argument("--exploit-hours", type=_non_negative, default=None,
                   help="robot hours of the exploit phase (default: the scenario's personality)")
    p.add_argument("--json", action="store_true", help="print exactly one JSON object on stdout")
    p.add_argument("--quiet", action="store_true", help="no progress on stderr")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="maggie",
        description="Maggie's motivated decision system: learn, by Object Q-Learning, which skill "
                    "keeps the robot's wellbeing high.")
    parser.add_argument("--version", action="version", version=f"maggie-hw {__version__}")
    # e.g. source <(maggie --print-completion bash)
    shtab.add_argument_to(parser, ["--print-completion"],
                          help="print a shell completion script and exit")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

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
    sim.set_defaults(func=cmd_simulate)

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
    tr.add_argument("--quiet", action="store_true", help="no progress on stderr")
    tr.set_defaults(func=cmd_train)

    run = sub.add_parser(
        "run", help="run the experiment through drivers, machines and skills on a CAN bus",
        description="The full robot stack — CAN drivers, object state machines, skills — runs the "
                    "explore/exploit protocol. With --bus virtual (the default) the lab's boards are "
                    "emulated in this process on a virtual bus; otherwise the bus comes from "
                    "python-can's configuration (can.Bus(config_context='maggie'): can.conf, "
                    "CAN_INTERFACE/CAN_CHANNEL), overridden by -i/-c/-b, e.g. "
                    "'-i slcan -c /dev/pts/3' against 'maggie hardware-sim --slcan'. "
                    "Prints the same table as simulate (--json: the same JSON, one policy).")
    _add_scenario(run)
    run.add_argument("--bus", choices=("virtual", "config"), default=None,
                     help="virtual: emulated boards in this process; config: python-can's "
                          "configuration (implied by -i/-c) [default: virtual]")
    run.add_argument("-i", "--interface", help="python-can interface (slcan, socketcan, virtual, ...)")
    run.add_argument("-c", "--channel", help="python-can channel (/dev/maggie-can, can0, ...)")
    run.add_argument("-b", "--bitrate", type=int, help="bit rate, for interfaces that set it")
    run.add_argument("--bus-option", action="append", default=[], metavar="KEY=VALUE",
                     help="extra keyword for can.Bus, e.g. sleep_after_open=0 (repeatable)")
    run.add_argument("--policy", choices=ALL_POLICIES, default="oql",
                     help="(default: oql; model-based plans in a process of its own unless --lockstep)")
    run.add_argument("--prior", metavar="NAME|FILE",
                     help="virtual lab: what the robot is told of the world the emulated boards live "
                          "in (--scenario); a scenario of its structure with other numbers")
    run.add_argument("--lockstep", action="store_true",
                     help="virtual lab: the robot stack and the emulated boards step together on one "
                          "discrete-event clock, as fast as the CPU allows: the same run every time, "
                          "and planning never keeps the world waiting (--time-scale sets bus time "
                          "against robot time)")
    _add_phases_and_output(run)
    run.add_argument("--time-scale", type=_time_scale, default=None,
                     help="robot seconds per wall second (default: 1000 on the virtual lab, 1 on "
                          "a configured bus; give the same value to hardware-sim)")
    run.add_argument("--seed", type=int, default=0,
                     help="seed of the agent (and of the virtual lab) (default: 0)")
    run.add_argument("--can-log", metavar="FILE",
                     help="record every frame with can.Logger (.log, .asc, .blf, .csv, ...)")
    run.add_argument("--decision-log", metavar="FILE",
                     help="write every step to this SQLite decision log, as maggied does")
    run.add_argument("--initial-tables", metavar="FILE.npz",
                     help="start from these tables (from 'maggie train'; this scenario's structure)")
    run.set_defaults(func=cmd_run)

    hw = sub.add_parser(
        "hardware-sim", help="serve the lab's emulated boards (slcan on a pty, or any bus)",
        description="Play the robot's hardware — base, battery board, IR board around the simulated "
                    "lab — until stopped (Ctrl-C or SIGTERM). With --slcan an slcan USB-CAN adapter "
                    "is emulated on a pseudo-terminal whose path is printed on stdout; the robot "
                    "opens it with python-can's slcan interface; SIGUSR1 makes that adapter send "
                    "one byte of line noise (0xFF), to try the robot's bus recovery (held until "
                    "the robot has opened the channel, if it has not yet). Otherwise "
                    "the boards sit on the configured python-can bus.")
    _add_scenario(hw)
    hw.add_argument("--slcan", action="store_true", help="emulate an slcan adapter on a pty")
    hw.add_argument("-i", "--interface", help="python-can interface, without --slcan")
    hw.add_argument("-c", "--channel", help="python-can channel, without --slcan")
    hw.add_argument("--time-scale", type=_time_scale, default=1.0,
                    help="robot seconds per wall second, the same as the robot's (default: 1)")
    hw.add_argument("--seed", type=int, default=0,
                    help="seed of the lab, for the CD's random ends (default: 0)")
    hw.set_defaults(func=cmd_hardware_sim)

    rp = sub.add_parser("report", help="Table 3 from a decision log",
                        description="Sum a maggied decision log's exact per-step integrals per phase "
                                    "and print the Table-3 summary (mean Wb, secure-area time, "
                                    "depletions, decisions).")
    rp.add_argument("log", help="decisions.sqlite of a maggied state directory")
    rp.add_argument("--json", action="store_true", help="print exactly one JSON object")
    rp.set_defaults(func=cmd_report)

    ex = sub.add_parser("export", help="a decision log or a frame log as MCAP (Foxglove, PlotJuggler)",
                        description="Write a decision log (decisions.sqlite, or 'maggie simulate/run "
                                    "--decision-log') as MCAP: one typed JSON channel per part of a "
                                    "step (/maggie/step, /maggie/drives, /maggie/motivations, "
                                    "/maggie/states, /maggie/readings ...) at robot time, and "
                                    "model-based's plans with their estimates from the journal beside "
                                    "it. A frame log python-can reads (.asc, .blf, .log, .trc ...) "
                                    "becomes /can/frames and one decoded channel per DBC message. "
                                    "Each channel's clock is stated in the file's 'clocks' record.")
    ex.add_argument("source", help="decisions.sqlite, or a python-can frame log")
    ex.add_argument("-o", "--out", help="the MCAP file (default: SOURCE with the suffix .mcap)")
    ex.add_argument("--json", action="store_true", help="print exactly one JSON object")
    ex.set_defaults(func=cmd_export)

    cal = sub.add_parser("calibrate", help="measure a scenario's numbers from a decision log",
                         description="Estimate, from a decision log (maggied's decisions.sqlite, or "
                                     "one written by 'maggie simulate/run --decision-log'), every "
                                     "number of the scenario the robot's decision points show — "
                                     "action durations, drive growth, level rates, event means — "
                                     "each with its count and 95 % interval, and write the prior "
                                     "scenario with the numbers measured well enough replaced "
                                     "(the rest kept, and why). Prints prior against measured.")
    cal.add_argument("log", help="the decision log (SQLite)")
    cal.add_argument("--scenario", metavar="NAME|FILE", default=None,
                     help="the prior: the scenario the robot ran (default: the log's, if bundled)")
    cal.add_argument("-o", "--output", metavar="FILE.toml", help="write the calibrated scenario here")
    cal.add_argument("--name", help="the calibrated scenario's name (default: PRIOR_calibrated)")
    cal.add_argument("--min-count", type=_positive_int, default=5,
                     help="measurements a number needs to replace the prior's (default: 5)")
    cal.add_argument("--max-spread", type=_positive_float, default=0.5,
                     help="... with its 95 %% interval within this fraction of it (default: 0.5)")
    cal.add_argument("--json", action="store_true", help="print exactly one JSON object")
    cal.set_defaults(func=cmd_calibrate)

    pl = sub.add_parser("plot", help="figures from a decision log (PNG, matplotlib)",
                        description="Write the paper's Fig 4/5 (Q-values per object state for each "
                                    "dominant motivation), wellbeing over time with the secure area "
                                    "shaded, and drives over time.")
    pl.add_argument("log", help="decisions.sqlite of a maggied state directory")
    pl.add_argument("--scenario", metavar="NAME|FILE", default=None,
                    help="the log's scenario as a file, when it is not a bundled one (default: the "
                         "one the log names; another scenario is refused)")
    pl.add_argument("-o", "--out-dir", default="plots", help="directory for the PNG files")
    pl.set_defaults(func=cmd_plot)

    co = sub.add_parser("console", help="operate a running maggied through its control socket",
                        description="Client of maggied's control socket. 'watch' is a live view of "
                                    "drives, motivations, object states, the current skill, Wb and "
                                    "the boards; 'dashboard-url' prints the address of the page "
                                    "maggied serves in a browser ([maggied.dashboard]), with a token.")
    co.add_argument("action", choices=("status", "watch", "phase", "estop", "release", "pause",
                                       "resume", "qtable", "save", "load", "dashboard-url"))
    co.add_argument("value", nargs="?", help="for 'phase': explore or exploit; for 'load': a tables "
                                             "file (maggie train), checked, journaled, then applied; "
                                             "for 'dashboard-url': operator (default) or viewer, "
                                             "whose token the address carries")
    co.add_argument("--socket", default=None,
                    help="control socket (default: $MAGGIE_SOCKET or /run/maggie/control.sock)")
    co.add_argument("--json", action="store_true", help="print the raw JSON reply")
    co.add_argument("--count", type=int, default=0, help="watch: stop after this many frames")
    co.add_argument("--interval", type=float, default=0.5, help="watch: seconds between frames")
    co.set_defaults(func=cmd_console)

    dg = sub.add_parser("diagrams", help="write Mermaid diagrams of the state machines",
                        description="Draw the skill lifecycle and one machine per scenario object, "
                                    "from the machines the robot runs, as a Markdown page.")
    _add_scenario(dg)
    dg.add_argument("-o", "--output", help="file to write (default: stdout)")
    dg.set_defaults(func=cmd_diagrams)

    sw = sub.add_parser(
        "sweep", help="run many personalities x scenarios x seeds, on every core or a Ray cluster",
        description="'maggie sweep SPEC.toml' runs every run of a sweep spec (its [grid]: every "
                    "combination of the values given for scenario keys, for each scenario, policy "
                    "and seed) or searches its [search] ranges with Optuna for the setting that "
                    "scores best on its metric, then judges the best on held-out seeds against the "
                    "scenario as written. Results go to one CSV table, a run's rows written as it "
                    "finishes: a sweep stopped at any moment resumes without redoing a finished "
                    "run. 'maggie sweep report RESULTS.csv' summarises a table (mean ± 95 % CI "
                    "over seeds per setting) and, with --plots, draws the metric over each key "
                    "and a heatmap over two. See the README for the spec's format.")
    sw.add_argument("target", metavar="SPEC.toml|report", help="a sweep spec, or 'report'")
    sw.add_argument("table", nargs="?", metavar="RESULTS.csv", help="with report: the results table")
    sw.add_argument("-o", "--output", metavar="RESULTS.csv",
                    help="the results table to write or resume (default: next to the spec, "
                         "SPEC.results.csv)")
    where = sw.add_mutually_exclusive_group()
    where.add_argument("--jobs", type=_positive_int, default=None,
                       help="local worker processes (default: every core here; the rows do not "
                            "depend on it)")
    where.add_argument("--ray", metavar="auto|local|ADDRESS",
                       help="run as Ray tasks: 'auto' joins the cluster this machine knows of (else "
                            "starts one here), 'local' starts one here, or a cluster's address "
                            "(needs the 'ray' extra)")
    sw.add_argument("--storage", metavar="FILE.db",
                    help="with [search]: the Optuna study's SQLite storage (default: SPEC.optuna.db)")
    sw.add_argument("--metric", default=None, metavar="PHASE.FIGURE",
                    help="with report: what to summarise (default: exploit.secure_fraction; figures: "
                         "secure_fraction, wellbeing_mean, depletions, decisions)")
    sw.add_argument("--plots", metavar="DIR", help="with report: write the PNGs into DIR")
    sw.add_argument("--heatmap", metavar="KEY,KEY", help="with report: the two keys of the heatmap "
                                                           "(default: the first two that vary)")
    sw.add_argument("--top", type=_positive_int, default=None,
                    help="with report: only the N best settings")
    sw.add_argument("--quiet", action="store_true", help="no progress on stderr")
    sw.set_defaults(func=cmd_sweep)

    sc = sub.add_parser("scenario", help="validate a scenario file and describe it, or generate one",
                        description="maggie scenario [NAME|FILE]: load and validate a scenario; print "
                                    "its objects, states and actions (exit status 2 with the file, "
                                    "key and line on error). maggie scenario generate --family "
                                    "distractors|docks --count N [-o FILE]: the lab plus N lamps that "
                                    "matter to nothing, or N more docking stations that do, as "
                                    "scenario TOML (stdout without -o).")
    sc.add_argument("file", nargs="?", default="lab", metavar="NAME|FILE|generate")
    sc.add_argument("--family", choices=("distractors", "docks"), help="with generate: what to add")
    sc.add_argument("--count", type=int, help="with generate: how many objects to add")
    sc.add_argument("-o", "--output", help="with generate: the file to write")
    sc.set_defaults(func=cmd_scenario)
    return parser


def _positive_int(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a whole number >= 1, got {text}")
    return value


def _positive_float(text: str) -> float:
    value = float(text)
    if not value > 0:
        raise argparse.ArgumentTypeError(f"expected a number > 0, got {text}")
    return value


def _time_scale(text: str) -> float:
    from maggie_hw.clock import time_scale_problem

    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    problem = time_scale_problem(value)
    if problem:
        raise argparse.ArgumentTypeError(problem)
    return value


def _phase_hours(args: argparse.Namespace) -> dict[str, float] | None:
    hours = {}
    for phase in ("explore", "exploit"):
        value = getattr(args, f"{phase}_hours")
        if value is None:
            value = args.hours
        if value is not None:
            hours[phase] = value
    return hours or None


def _non_negative(text: str) -> float:
    value = float(text)
    if not value >= 0:
        raise argparse.ArgumentTypeError(f"expected a number >= 0, got {text}")
    return value


def cmd_simulate(args: argparse.Namespace) -> int:
    from maggie_hw.loop.compare import report
    from maggie_hw.planning.runs import all_tasks, run_all, task_work
    from maggie_hw.scenario import load_scenario
    from maggie_hw.ui.progress import RunProgress
    from maggie_hw.ui.tables import print_phase_table

    scenario = load_scenario(args.scenario)
    prior = load_scenario(args.prior) if args.prior else None
    if args.compare and args.policy is not None:
        raise ConfigError("--compare runs every policy: give --compare or --policy, not both")
    policies = list(ALL_POLICIES) if args.compare else args.policy or ["oql"]
    seeds = list(range(args.first_seed, args.first_seed + args.seeds))
    hours = _phase_hours(args)
    if args.plot and not args.curve:
        raise ConfigError("--plot draws learning curves: give --curve too")
    if args.initial_tables:
        _check_initial_tables(args.initial_tables, prior or scenario, policies)
    start = time.perf_counter()
    if args.curve:
        if args.decision_log:
            raise ConfigError("--decision-log records one run: not with --curve")
        return _simulate_curve(args, scenario, prior, policies, seeds, hours, start)
    if args.decision_log:
        results = _simulate_logged(args.decision_log, scenario, prior, policies, seeds, hours,
                                   args.initial_tables)
    else:
        work = sum(task_work(t) for t in all_tasks(scenario, policies, seeds, hours, prior))
        with RunProgress(work, enabled=not args.quiet, label="work") as progress:
            results = run_all(scenario, policies, seeds, hours=hours, prior=prior, jobs=args.jobs,
                              progress=lambda policy, seed, w: progress.advance(f"{policy} seed {seed}", w),
                              initial_tables=args.initial_tables)
    wall = time.perf_counter() - start
    out = report(scenario, results)
    if prior is not None:
        out["prior"] = prior.name
    if args.json:
        print_json(out)
    else:
        robot_h = sum(ph["hours"] for r in out["results"] for ph in r["phases"].values()) * len(seeds)
        told = "" if prior is None else f" (the learner told {prior.name})"
        print_phase_table(out, title=f"scenario {scenario.name}{told}: {len(seeds)} seeds per policy, "
                                     f"{robot_h:,.0f} robot-hours in {wall:.1f} s")
    return 0


def _check_initial_tables(path: str, told, policies) -> None:
    """Fail at once, in one line, when the tables cannot start these policies (before any run)."""
    import numpy as np

    from maggie_hw.planning.policies import policy_factory

    for policy in policies:
        policy_factory(policy, path)(told, np.random.SeedSequence(0))


def _advance_in_robot_time(progress, scenario, with_phase: bool):
    """A step hook moving ``progress`` (in robot seconds) by each step, naming its skill."""
    last = [0.0]

    def on_step(step) -> None:
        name = scenario.actions[step.decision.action].name
        progress.advance(f"{step.phase} {name} {step.status}" if with_phase else f"{name} {step.status}",
                         step.after.time_s - last[0])
        last[0] = step.after.time_s
    return on_step


def cmd_train(args: argparse.Namespace) -> int:
    from maggie_hw.loop.protocol import run_protocol
    from maggie_hw.planning.policies import policy_factory, save_policy
    from maggie_hw.scenario import load_scenario
    from maggie_hw.scenario.structure import check_same_structure
    from maggie_hw.sim.env import SimEnv
    from maggie_hw.ui.progress import RunProgress

    scenario = load_scenario(args.scenario)
    prior = load_scenario(args.prior) if args.prior else None
    if prior is not None:
        check_same_structure(scenario, prior)
    told = prior or scenario
    hours = told.personality.explore.hours if args.hours is None else args.hours
    start = time.perf_counter()
    with RunProgress(hours * 3600.0, enabled=not args.quiet, label="robot-s") as progress:
        on_step = _advance_in_robot_time(progress, scenario, with_phase=False)
        result = run_protocol(scenario, policy_factory(args.policy), args.seed, SimEnv(scenario),
                              hours={"explore": hours, "exploit": 0.0}, on_step=on_step, prior=prior)
    assert result.agent is not None
    explore = result.phases["explore"]
    save_policy(result.agent.policy, told, args.output,
                extra={"trained": {"policy": args.policy, "world": scenario.name, "told": told.name,
                                   "hours": hours, "seed": args.seed, "secure_fraction":
                                   explore.secure_fraction if explore.decisions else None}})
    secure = f", {100 * explore.secure_fraction:.1f} % secure" if explore.decisions else ""
    told_note = "" if prior is None else f" (told {told.name})"
    print(f"maggie train: {args.policy} on {scenario.name}{told_note}, {hours:g} robot-hours explored "
          f"in {time.perf_counter() - start:.2f} s"
          + f" ({explore.decisions} decisions{secure}); wrote {args.output}")
    return 0


def _simulate_logged(path: str, scenario, prior, policies, seeds, hours, initial_tables):
    """One run, every step in a decision log."""
    from maggie_hw.planning.policies import simulate

    if len(policies) != 1 or len(seeds) != 1:
        raise ConfigError(f"--decision-log records one run: give one --policy and --seeds 1 "
                          f"(got {len(policies)} policies x {len(seeds)} seeds)")
    with _StepRecorder(path, scenario, policies[0]) as recorder:
        result = simulate(scenario, policies[0], seeds[0], hours=hours, prior=prior,
                          on_step=recorder.record, initial_tables=initial_tables)
    return {policies[0]: [result]}


class _StepRecorder:
    """A decision log that a run writes its steps to (``on_step``); refuses an existing file."""

    def __init__(self, path: str, scenario, policy: str) -> None:
        from pathlib import Path

        from maggie_hw.service.decision_log import DecisionLog, StepRows

        if Path(path).exists():
            raise ConfigError(f"{path}: exists; a decision log is written afresh (remove it first)")
        self.rows = StepRows(scenario)
        self.log = DecisionLog(path, scenario.name, policy=policy)

    def record(self, step) -> None:
        self.log.record(self.rows.row(step, step.start.time_s))

    def __enter__(self) -> _StepRecorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.log.close()


def _simulate_curve(args: argparse.Namespace, scenario, prior, policies, seeds, hours, start) -> int:
    from pathlib import Path

    from maggie_hw.planning.runs import curve_tasks, learning_curve, task_work
    from maggie_hw.ui.curves import plot_curves, print_curve_table
    from maggie_hw.ui.progress import RunProgress

    if hours and "explore" in hours and args.explore_hours is not None:
        raise ConfigError("--curve sets the explore hours itself (--curve-hours); give --exploit-hours only")
    exploit = (hours or {}).get("exploit")
    work = sum(task_work(t) for t in curve_tasks(scenario, policies, seeds, args.curve_hours, exploit, prior))
    with RunProgress(work, enabled=not args.quiet, label="work") as progress:
        out = learning_curve(scenario, policies, seeds, args.curve_hours, exploit, prior, args.jobs,
                             progress=lambda policy, seed, w: progress.advance(f"{policy} seed {seed}", w),
                             initial_tables=args.initial_tables)
    wall = time.perf_counter() - start
    if args.plot:
        out["plot"] = str(plot_curves(out, Path(args.plot)))
    if args.json:
        print_json(out)
    else:
        told = "" if prior is None else f" (the learner told {prior.name})"
        print_curve_table(out, f"scenario {scenario.name}{told}: secure area % in the "
                               f"{out['exploit_hours']:g} h exploit phase after exploring H hours, "
                               f"{len(seeds)} seeds ({wall:.0f} s)")
        if args.plot:
            print(f"plot: {out['plot']}")
    return 0


def _policy_list(text: str) -> list[str]:
    names = [x.strip() for x in text.split(",") if x.strip()]
    unknown = [n for n in names if n not in ALL_POLICIES]
    if not names or unknown:
        raise argparse.ArgumentTypeError(f"unknown policy {', '.join(unknown) or text!r} "
                                         f"(choose from {', '.join(ALL_POLICIES)})")
    return names


def _hours_list(text: str) -> list[float]:
    try:
        values = [float(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected hours like 0.5,1,6, got {text!r}") from None
    if not values or any(not v > 0 for v in values):
        raise argparse.ArgumentTypeError(f"expected positive hours like 0.5,1,6, got {text!r}")
    return values


def cmd_run(args: argparse.Namespace) -> int:
    import contextlib

    import can

    from maggie_hw.clock import Clock, ManualClock, ScaledClock, make_clock
    from maggie_hw.lab.buses import (
        describe_bus,
        open_configured_bus,
        open_robot_bus,
        parse_bus_options,
        python_can_configuration,
    )
    from maggie_hw.lab.frame_log import open_frame_log
    from maggie_hw.lab.link import UP, LinkChange
    from maggie_hw.lab.session import robot_on_bus
    from maggie_hw.loop.compare import report
    from maggie_hw.loop.protocol import run_protocol
    from maggie_hw.planning.background import OnlinePlanning
    from maggie_hw.planning.policies import policy_factory
    from maggie_hw.scenario import load_scenario
    from maggie_hw.scenario.structure import check_same_structure
    from maggie_hw.ui.progress import RunProgress
    from maggie_hw.ui.tables import print_phase_table

    scenario = load_scenario(args.scenario)
    prior = load_scenario(args.prior) if args.prior else None
    if prior is not None:
        check_same_structure(scenario, prior)
    told = prior or scenario
    if args.initial_tables:
        _check_initial_tables(args.initial_tables, told, [args.policy])
    named = {k: v for k, v in {"interface": args.interface, "channel": args.channel,
                               "bitrate": args.bitrate}.items() if v}
    if args.bus == "virtual" and named:
        raise ConfigError("--bus virtual emulates its own boards; -i/-c/-b name a configured bus")
    found, source = ({}, "") if args.bus == "virtual" or named else python_can_configuration()
    configured = bool(named or found or args.bus == "config")
    if configured and (prior is not None or args.lockstep):
        raise ConfigError(f"{'--prior' if prior is not None else '--lockstep'} goes with the virtual lab: "
                          "on a configured bus the world is the real one, in real time, and the robot "
                          "is told --scenario")
    scale = args.time_scale or (1.0 if configured else 1000.0)
    # the bus first, always: nobody should believe they drive the robot while in the simulator
    if configured:
        which = describe_bus({**found, **named}) or "python-can's configuration"
        origin = "the command line" if named else (source or "python-can's configuration")
        print(f"maggie run: the robot's bus, {which} (from {origin}), time scale {scale:g}",
              file=sys.stderr, flush=True)
    else:
        timing = "in lockstep (one discrete-event clock)" if args.lockstep else f"time scale {scale:g}"
        told_of = "" if prior is None else f", the robot told {prior.name}"
        print(f"maggie run: the emulated lab on an in-process virtual bus ({scenario.name}{told_of}), "
              f"{timing} (no CAN interface is configured; -i/-c, CAN_INTERFACE/CAN_CHANNEL or can.conf "
              "name a real one)", file=sys.stderr, flush=True)
    clock: Clock = ManualClock(scale=scale) if args.lockstep else \
        make_clock(scale) if configured else ScaledClock(scale)
    hours = _phase_hours(args)
    total_s = 3600.0 * sum((hours or {}).get(p, getattr(told.personality, p).hours)
                           for p in ("explore", "exploit"))
    options = parse_bus_options(args.bus_option)
    start = time.perf_counter()
    with contextlib.ExitStack() as stack:
        named = {"interface": args.interface, "channel": args.channel, "bitrate": args.bitrate}
        bus_options = {**options, **named} if configured else None
        bus = open_robot_bus(stack, scenario, clock, args.seed, bus_options,
                             receive_own_messages=True)
        listeners: list[can.Listener] = []
        if args.can_log:
            # the notifier stops its listeners, the logger among them: no stop of our own
            listeners.append(open_frame_log(args.can_log))
        reopens = 0

        def bus_changed(change: LinkChange) -> None:
            nonlocal reopens
            reopens += change.state == UP
            print(f"maggie run: {change.message}", file=sys.stderr, flush=True)

        # a configured bus is kept: reopened when its reads keep failing, as maggied does
        reopen = (lambda: open_configured_bus(**bus_options)) if bus_options is not None else None
        env = stack.enter_context(robot_on_bus(scenario, bus, clock, extra_listeners=listeners,
                                               reopen=reopen, on_change=bus_changed))
        progress = stack.enter_context(RunProgress(total_s, enabled=not args.quiet, label="robot-s"))
        on_step = _advance_in_robot_time(progress, scenario, with_phase=True)
        recorder = stack.enter_context(_StepRecorder(args.decision_log, scenario, args.policy)) \
            if args.decision_log else None
        online = None
        if args.policy == MODEL_BASED and not args.lockstep:
            # the world does not wait: planning in a process of its own, plans swapped in after a step
            online = OnlinePlanning(args.initial_tables)
            stack.callback(online.close)

        def on_step_logged(step):
            # boards of their own (another process, the robot) may keep another time; the
            # virtual lab shares the robot's clock, where lateness is lag, warned about below
            if configured and (problem := env.pace.problem(scale)) is not None:
                raise ConfigError(f"{problem}: give hardware-sim and maggie run the same --time-scale")
            on_step(step)
            if recorder is not None:
                recorder.record(step)
            if online is not None:
                online.swap()

        policy = online.factory if online is not None else args.policy \
            if args.initial_tables is None and args.policy != MODEL_BASED else \
            policy_factory(args.policy, args.initial_tables)
        result = run_protocol(scenario, policy, args.seed, env, hours=hours, on_step=on_step_logged,
                              prior=prior)
        drops = env.drivers.drops.snapshot()
        lag = env.lag.report(scale)
    wall = time.perf_counter() - start
    out = report(scenario, {args.policy: [result]})
    out["bus"] = "virtual" if not configured else describe_bus({**found, **named}) or "configured"
    out["time_scale"] = scale
    out["lockstep"] = args.lockstep
    if prior is not None:
        out["prior"] = prior.name
    if online is not None:
        out["plans_swapped_in"] = online.swaps
    out["dropped_frames"] = drops
    out["bus_reopens"] = reopens
    out["lag"] = lag
    if lag["distorting"]:
        print(f"maggie run: warning: each skill ended {lag['robot_s']:.2f} robot-s late on average "
              f"({100 * lag['fraction']:.1f} % of a skill; {lag['wall_ms']:.2f} ms of wall time for the "
              f"decision, the update and the frames' round trip): at time scale {scale:g} the results "
              f"are distorted; about {faithful_scale(scale, lag['fraction']):g} or less is faithful",
              file=sys.stderr)
    if args.json:
        print_json(out)
    else:
        robot_h = sum(ph["hours"] for ph in out["results"][0]["phases"].values())
        print_phase_table(out, title=f"scenario {scenario.name} on the {out['bus']} bus: "
                                     f"{robot_h:.1f} robot-hours in {wall:.1f} s "
                                     f"({'in lockstep' if args.lockstep else f'time scale {scale:g}'}); "
                                     f"skills end {lag['robot_s']:.2f} robot-s late "
                                     f"({100 * lag['fraction']:.2f} % of a skill); "
                                     f"dropped frames: {drops or 'none'}"
                                     + (f"; bus reopened {reopens} time{'s' * (reopens != 1)}"
                                        if reopens else ""))
    return 0


def faithful_scale(scale: float, fraction: float) -> float:
    """The time scale at which the same wall-time lag would be 1 % of a skill, rounded down."""
    if fraction <= 0:
        return scale
    target = scale * 0.01 / fraction
    magnitude = 10 ** math.floor(math.log10(target))
    return math.floor(target / magnitude) * magnitude


def cmd_hardware_sim(args: argparse.Namespace) -> int:
    import signal
    import threading
    import uuid

    import can
    import numpy as np

    from maggie_hw.clock import Dispatcher, make_clock
    from maggie_hw.lab.buses import open_configured_bus
    from maggie_hw.loop.protocol import seeds_for
    from maggie_hw.protocol import Codec
    from maggie_hw.scenario import load_scenario
    from maggie_hw.sim.hardware import LabHardware
    from maggie_hw.sim.slcan_pty import SlcanPtyAdapter
    from maggie_hw.sim.world import World
    from maggie_hw.wiring import LAB_WIRING

    if args.slcan and (args.interface or args.channel):
        raise ConfigError("hardware-sim: --slcan emulates its own adapter on a pty; -i/-c name a "
                          "python-can bus to serve instead: give one or the other")
    scenario = load_scenario(args.scenario)
    clock = make_clock(args.time_scale)
    world_seed, _ = seeds_for(args.seed)
    world = World(scenario, np.random.default_rng(world_seed))
    stop = threading.Event()
    noise = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    signal.signal(signal.SIGUSR1, lambda *_: noise.set())
    buses: list[can.BusABC] = []
    notifiers: list[Dispatcher] = []
    adapter = None
    try:
        if args.slcan:
            channel = f"maggie-hw-{uuid.uuid4().hex[:8]}"
            board_bus = can.Bus(interface="virtual", channel=channel)
            adapter_bus = can.Bus(interface="virtual", channel=channel)
            buses += [board_bus, adapter_bus]
            adapter = SlcanPtyAdapter(adapter_bus)
            notifiers.append(clock.notifier(adapter_bus, [adapter]))
            adapter.start_bridge()
        else:
            board_bus = open_configured_bus(args.interface, args.channel)
            buses.append(board_bus)
        hardware = LabHardware(board_bus, Codec(), clock, world, LAB_WIRING)
        notifiers.append(clock.notifier(board_bus, [hardware.listener]))
        hardware.start_hardware()
        where = adapter.path if adapter else f"{board_bus.channel_info}"
        print(where, flush=True)
        print(f"maggie hardware-sim: lab boards on {where} (time scale {args.time_scale:g}); "
              "Ctrl-C to stop", file=sys.stderr, flush=True)
        while not stop.wait(0.05):
            if noise.is_set() and adapter is not None:
                noise.clear()
                when = "sent to the robot" if adapter.line_noise() else \
                    "held until the robot opens the channel"
                print(f"maggie hardware-sim: one byte of line noise (0xFF) {when}",
                      file=sys.stderr, flush=True)
        hardware.stop_hardware()
    finally:
        for n in notifiers:
            n.stop()
        if adapter is not None:
            adapter.stop_bridge()
        for b in buses:
            b.shutdown()
    return 0


def cmd_report(args: argparse.Namespace) -> int:
    from maggie_hw.service.decision_log import DecisionLog
    from maggie_hw.service.report import report_from_log
    from maggie_hw.ui.tables import print_phase_table

    log = DecisionLog(args.log, create=False)
    try:
        out = report_from_log(log)
    finally:
        log.close()
    if args.json:
        print_json(out)
    else:
        print_phase_table(out, title=f"{args.log}: scenario {out['scenario']}")
    return 0


def cmd_export(args: argparse.Namespace) -> int:
    from maggie_hw.service.export import export

    source = Path(args.source)
    out = Path(args.out) if args.out else source.with_suffix(".mcap")
    if out.suffix != ".mcap":
        raise ConfigError(f"-o {out}: an MCAP file's name ends in .mcap")
    if out.resolve() == source.resolve():
        raise ConfigError(f"-o {out}: is the source itself")
    start = time.perf_counter()

    def told(n: int) -> None:
        print(f"\rmaggie export: {n:,} read", end="", file=sys.stderr, flush=True)

    counts = export(source, out, told if sys.stderr.isatty() else None)
    seconds = time.perf_counter() - start
    if sys.stderr.isatty():
        print(file=sys.stderr)
    size = out.stat().st_size
    if args.json:
        print_json({"out": str(out), "bytes": size, "seconds": seconds, "channels": counts})
        return 0
    print(f"{out}: {sum(counts.values()):,} messages on {len(counts)} channels, "
          f"{size / 1e6:.2f} MB, in {seconds:.1f} s")
    for topic, n in counts.items():
        print(f"  {topic:<28} {n:>9,}")
    return 0


def cmd_calibrate(args: argparse.Namespace) -> int:
    from pathlib import Path

    from maggie_hw.scenario import bundled_scenarios, parse_scenario, scenario_text
    from maggie_hw.service import calibrate as cal
    from maggie_hw.service.decision_log import DecisionLog
    from maggie_hw.ui.tables import print_calibration

    spec = args.scenario
    if spec is None:
        log = DecisionLog(args.log, create=False)
        name = log.scenario
        log.close()
        if name not in bundled_scenarios():
            raise ConfigError(f"{args.log}: a log of scenario {name!r}, which is not bundled: give "
                              "the scenario file the robot ran with --scenario")
        spec = name
    text, source = scenario_text(spec)
    prior = parse_scenario(text, source=source)
    records = cal.read_log(args.log, prior)
    results = cal.calibrate(prior, records, args.min_count, args.max_spread)
    out = None
    if args.output:
        out = Path(args.output)
        cal.write(out, cal.calibrated_toml(text, prior, results, args.name))
    if args.json:
        print_json({"log": args.log, "prior": prior.name, "steps": len(records),
                    "output": str(out) if out else None,
                    "numbers": [{"key": c.estimate.key, "unit": c.estimate.unit, "prior": c.estimate.prior,
                                 "measured": c.estimate.measured, "ci95": c.estimate.ci,
                                 "count": c.estimate.count, "used": c.used, "why": c.why}
                                for c in results]})
    else:
        print_calibration(results, f"{args.log}: {len(records)} steps, prior {prior.name}")
        used = sum(c.used for c in results)
        where = f"; wrote {out}" if out else " (-o FILE writes the calibrated scenario)"
        print(f"{used} of {len(results)} numbers measured well enough to replace the prior's{where}")
    return 0


def cmd_plot(args: argparse.Namespace) -> int:
    from pathlib import Path

    from maggie_hw.scenario import load_scenario
    from maggie_hw.service.decision_log import DecisionLog
    from maggie_hw.service.plots import plot_all

    log = DecisionLog(args.log, create=False)
    try:
        scenario = load_scenario(args.scenario or log.scenario or "lab")
        if log.scenario and scenario.name != log.scenario:
            raise ConfigError(f"{args.log}: a log of scenario {log.scenario!r}, not of {scenario.name!r}: "
                              "leave --scenario out (or give the file of that scenario)")
        for path in plot_all(log, scenario, Path(args.out_dir)):
            print(path)
    finally:
        log.close()
    return 0


def cmd_console(args: argparse.Namespace) -> int:
    import os

    from maggie_hw.ui.console import run_console

    path = args.socket or os.environ.get("MAGGIE_SOCKET", "/run/maggie/control.sock")
    return run_console(path, args.action, args.value, as_json=args.json, count=args.count,
                       interval=args.interval)


def cmd_diagrams(args: argparse.Namespace) -> int:
    from pathlib import Path

    from maggie_hw.fsm.diagrams import machines_page
    from maggie_hw.scenario import load_scenario

    page = machines_page(load_scenario(args.scenario))
    if args.output:
        Path(args.output).write_text(page, encoding="utf-8")
    else:
        sys.stdout.write(page)
    return 0


def cmd_sweep(args: argparse.Namespace) -> int:
    if args.target == "report":
        return _sweep_report(args)
    for option in ("metric", "plots", "heatmap", "top", "table"):
        if getattr(args, option) is not None:
            raise ConfigError(f"{'a second file' if option == 'table' else '--' + option} goes with "
                              "'maggie sweep report RESULTS.csv'")
    from maggie_hw.planning.runs import default_jobs
    from maggie_hw.sweep.backends import Backend, LocalBackend, RayBackend
    from maggie_hw.sweep.execute import execute
    from maggie_hw.sweep.search import complete_trials, open_study, run_search, search_runs
    from maggie_hw.sweep.spec import load_spec
    from maggie_hw.sweep.table import ResultsTable
    from maggie_hw.ui.progress import RunProgress

    spec_path = Path(args.target)
    spec = load_spec(spec_path)
    output = Path(args.output) if args.output else spec_path.with_suffix(".results.csv")
    if spec.search is None and args.storage:
        raise ConfigError("--storage is the study's: it goes with a spec that has a [search]")
    start = time.perf_counter()
    # the backend first: a cluster that cannot be reached leaves no results file behind
    backend: Backend = RayBackend(args.ray) if args.ray else LocalBackend(args.jobs or default_jobs())
    with backend, ResultsTable(output, spec.keys) as table:
        if table.repaired:
            print(f"maggie sweep: {output}: cut off a run torn by a stop ({table.repaired} bytes)",
                  file=sys.stderr)
        for why in table.rejected:
            print(f"maggie sweep: {why}: not used; the run is done again", file=sys.stderr)
        where = f"{backend.workers} {backend.name} worker{'s' if backend.workers > 1 else ''}"
        if spec.search is None:
            tasks = spec.tasks()
            already = sum(t.run_id in table.done for t in {t.run_id: t for t in tasks}.values())
            total = len({t.run_id for t in tasks})
            print(f"maggie sweep: {spec.name}: {total} runs ({already} done before), on {where}, "
                  f"into {output}", file=sys.stderr)
            with RunProgress(total, enabled=not args.quiet, done=already, rate=True) as progress:
                execute(tasks, table, backend,
                        lambda t, _: progress.advance(f"{t.policy} {t.world.name} seed {t.seed}"))
            print(f"maggie sweep: {total} runs in {output} ({total - already} run now, in "
                  f"{time.perf_counter() - start:.1f} s); summary: maggie sweep report {output}",
                  file=sys.stderr)
            return 0
        storage = Path(args.storage) if args.storage else spec_path.with_suffix(".optuna.db")
        print(f"maggie sweep: {spec.name}: searching {', '.join(spec.keys)} for the best "
              f"{spec.search.metric} ({spec.search.trials} trials of {len(spec.seeds)} seeds), "
              f"on {where}; study in {storage}, runs in {output}", file=sys.stderr)
        done = complete_trials(open_study(spec, storage))
        with RunProgress(search_runs(spec, done), enabled=not args.quiet, rate=True) as progress:
            def trial_done(number: int, params: dict, value: float, best: float) -> None:
                progress.note(f"maggie sweep: trial {number}: {value:.4f} (best so far {best:.4f})")
            result = run_search(spec, table, backend, storage,
                                lambda t, _: progress.advance(f"{t.policy} seed {t.seed}"),
                                trial_done)
    _print_search(spec, result)
    return 0


def _print_search(spec, result) -> None:
    import tomli_w

    from maggie_hw.loop.stats import mean_ci95
    from maggie_hw.sweep.spec import nest
    from maggie_hw.ui.sweep_report import metric_label, metric_scale
    from maggie_hw.ui.tables import plus_minus

    assert spec.search is not None
    metric = spec.search.metric
    scale = metric_scale(metric)
    print(f"{spec.name}: best of {result.trials} trials, {metric_label(metric)} "
          f"{result.best_value * scale:.2f} on the {len(spec.seeds)} tuning seeds")
    print(f"on {len(spec.search.holdout_seeds)} held-out seeds (mean ± 95 % CI):")
    # the same seeds (and scenarios, policies) in the same order: the difference is paired
    paired = [b - d for b, d in zip(result.best_holdout, result.default_holdout)]
    for name, values in (("as written", result.default_holdout), ("best found", result.best_holdout),
                         ("difference", paired)):
        mean, ci = mean_ci95(values)
        sign = "+" if name == "difference" and mean >= 0 else ""
        print(f"  {name:<11} {sign}{plus_minus(mean, ci, scale, 2)}"
              + (" (best minus as written, paired by seed)" if name == "difference" else ""))
    print("the best setting found, as a scenario's tables:\n")
    sys.stdout.write(tomli_w.dumps(nest(result.best_params)))


def _sweep_report(args: argparse.Namespace) -> int:
    from maggie_hw.sweep.spec import DEFAULT_METRIC
    from maggie_hw.sweep.summary import check_metric, lower_is_better, settings, varied
    from maggie_hw.sweep.table import read_table
    from maggie_hw.ui.sweep_report import plot_heatmap, plot_over_key, print_settings

    if args.table is None:
        raise ConfigError("maggie sweep report needs the results table: maggie sweep report RESULTS.csv")
    for option in ("output", "jobs", "ray", "storage"):
        if getattr(args, option) is not None:
            raise ConfigError(f"--{option} goes with 'maggie sweep SPEC.toml', not with report")
    metric = args.metric or DEFAULT_METRIC
    check_metric(metric)
    table = read_table(args.table)
    for why in table.rejected:
        print(f"maggie sweep report: {why}: not used (run the sweep again to redo it)", file=sys.stderr)
    found = settings(table, metric)
    if not found:
        raise ConfigError(f"{args.table}: no finished run yet")
    keys = varied(table, found)
    shown = found
    if args.top:
        sign = -1.0 if lower_is_better(metric) else 1.0
        shown = sorted(found, key=lambda s: -sign * s.mean_ci[0])[:args.top]
    runs = len({r["run_id"] for r in table.rows})
    print_settings(shown, table.keys, metric, f"{args.table}: {runs} runs, {len(found)} settings")
    if args.plots:
        heat = args.heatmap.split(",") if args.heatmap else keys[:2]
        unknown = [k for k in heat if k not in table.keys]
        if unknown or len(heat) != 2 or heat[0] == heat[1]:
            raise ConfigError(f"--heatmap: expected two different keys of the table "
                              f"({', '.join(table.keys) or 'it varies none'}), got {args.heatmap!r}")
        plots = Path(args.plots)
        written = []
        for k in keys:
            written.append(plot_over_key(found, table.keys, k, metric, plots / f"{_slug(k)}.png",
                                         [o for o in keys if o != k]))
        if len(keys) >= 2 or args.heatmap:
            written.append(plot_heatmap(found, table.keys, heat[0], heat[1], metric,
                                        plots / f"heatmap_{_slug(heat[0])}_{_slug(heat[1])}.png",
                                        [o for o in keys if o not in heat]))
        for w in written:
            print(f"maggie sweep report: wrote {w}", file=sys.stderr)
    return 0


def _slug(key: str) -> str:
    return "".join(c if c.isalnum() else "_" for c in key)


def cmd_scenario(args: argparse.Namespace) -> int:
    from maggie_hw.scenario import load_scenario

    if args.file == "generate":
        return _generate_scenario(args)
    if args.family or args.count is not None or args.output:
        raise ConfigError("--family, --count and -o go with 'maggie scenario generate'")
    s = load_scenario(args.file)
    print(f"scenario {s.name}: {s.description}  (digest {s.digest[:12]})")
    for o in s.objects:
        print(f"  object {o.name}: states {', '.join(o.states)} (starts {o.states[o.initial]})")
        for g in o.actions:
            a = s.actions[g]
            v = a.variation
            varies = (f" ±{v.spread:.0%} ({v.law})" if v.spread else "") + \
                (f", fails by itself {v.failure_probability:.1%}" if v.failure_probability else "") + \
                (f" (shown after {v.failure_s:g} s)" if v.failure_probability and v.failure_s is not None
                 else "") + (f", its drain ±{v.rate_spread:.0%} from run to run" if v.rate_spread else "")
            print(f"    action {a.name}: from {', '.join(o.states[x] for x in sorted(a.from_states))}, "
                  f"{a.duration_s:g} s{varies}")
    print("  drives: " + ", ".join(f"{d.name} -> {s.motivations[d.motivation]}" for d in s.drives))
    for lv in s.levels:
        r = lv.reading
        if r is not None:
            print(f"  level {lv.name}: read by a gauge every {r.period_s:g} s, noise {r.noise:g}"
                  + (f", in steps of {r.resolution:g}" if r.resolution else ""))
        if lv.fade_per_cycle:
            print(f"  level {lv.name}: loses {lv.fade_per_cycle:.3%} of its capacity per refill")
    base = {e.key: e.prior for e in _numbers(s)}
    for d in s.drift:
        changed = [k for k, v in ((e.key, e.prior) for e in _numbers(d.numbers)) if base.get(k) != v]
        print(f"  from hour {d.at_s / 3600:g}: {len(changed)} numbers change ({', '.join(changed)})")
    return 0


def _numbers(s: Scenario) -> list[Estimate]:
    """Every number of ``s`` the estimator knows, as its prior."""
    from maggie_hw.planning.estimate import Estimator
    return Estimator(s, 0.0).fit([]).items


def _generate_scenario(args: argparse.Namespace) -> int:
    from maggie_hw.scenario.families import generate
    from maggie_hw.storage import atomic_write_bytes

    if not args.family or args.count is None:
        raise ConfigError("maggie scenario generate needs --family (distractors or docks) and --count N")
    text = generate(args.family, args.count)
    if args.output:
        try:
            atomic_write_bytes(Path(args.output), text.encode())
        except OSError as exc:
            raise ConfigError(f"{args.output}: cannot write: {exc.strerror}") from None
        print(f"maggie scenario: wrote {args.output} (the lab and {args.count} {args.family})",
              file=sys.stderr)
    else:
        sys.stdout.write(text)
    return 0


EXIT_PIPE = 141                 # 128 + SIGPIPE: what a shell reports for coreutils in this case


def main(argv: Sequence[str] | None = None) -> int:
    """The ``maggie`` command. Output into a pipe whose reader is gone (``| head``) ends it
    quietly, as coreutils end, never with a traceback."""
    try:
        return _run(argv)
    except BrokenPipeError:
        _silence_stdout()
        return EXIT_PIPE


def _run(argv: Sequence[str] | None) -> int:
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


def _silence_stdout() -> None:
    """What is still buffered for the closed pipe goes nowhere: Python's flush at exit would
    otherwise fail again and say so on stderr (the recipe of Python's signal docs)."""
    if sys.stdout is sys.__stdout__ and sys.stdout is not None:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)


if __name__ == "__main__":
    sys.exit(main())
