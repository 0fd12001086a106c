"""``maggie run``: the experiment through drivers, machines and skills on a CAN bus."""

from __future__ import annotations

import argparse
import math
import sys
import time
from dataclasses import dataclass
from typing import Any

from maggie_hw.cli.options import _add_phases_and_output, _add_scenario, _phase_hours, _time_scale, show
from maggie_hw.cli.worlds import _advance_in_robot_time, _check_initial_tables, _StepRecorder, world_and_prior
from maggie_hw.decision.policies import ALL_POLICIES, MODEL_BASED
from maggie_hw.errors import ConfigError
from maggie_hw.wiring import check_boards


def add_to(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "run", help="run the experiment through drivers, machines and skills on a CAN bus",
        description="The full robot stack — CAN drivers, object state machines, skills — runs the "
                    "explore/exploit protocol. With --bus virtual (the default) the lab's boards are "
                    "emulated in this process on a virtual bus; otherwise the bus comes from "
                    "python-can's configuration (can.Bus(config_context='maggie'): can.conf, "
                    "CAN_INTERFACE/CAN_CHANNEL), overridden by -i/-c/-b, e.g. "
                    "'-i slcan -c /dev/pts/3' against 'maggie hardware-sim --slcan'. "
                    "Prints the same table as simulate (--json: the same JSON, one policy).")
    _add_scenario(p)
    p.add_argument("--bus", choices=("virtual", "config"), default=None,
                     help="virtual: emulated boards in this process; config: python-can's "
                          "configuration (implied by -i/-c) [default: virtual]")
    p.add_argument("-i", "--interface", help="python-can interface (slcan, socketcan, virtual, ...)")
    p.add_argument("-c", "--channel", help="python-can channel (/dev/maggie-can, can0, ...)")
    p.add_argument("-b", "--bitrate", type=int, help="bit rate, for interfaces that set it")
    p.add_argument("--bus-option", action="append", default=[], metavar="KEY=VALUE",
                     help="extra keyword for can.Bus, e.g. sleep_after_open=0 (repeatable)")
    p.add_argument("--policy", choices=ALL_POLICIES, default="oql",
                     help="(default: oql; model-based plans in a process of its own unless --lockstep)")
    p.add_argument("--prior", metavar="NAME|FILE",
                     help="virtual lab: what the robot is told of the world the emulated boards live "
                          "in (--scenario); a scenario of its structure with other numbers")
    p.add_argument("--lockstep", action="store_true",
                     help="virtual lab: the robot stack and the emulated boards step together on one "
                          "discrete-event clock, as fast as the CPU allows: the same run every time, "
                          "and planning never keeps the world waiting (--time-scale sets bus time "
                          "against robot time)")
    _add_phases_and_output(p)
    p.add_argument("--time-scale", type=_time_scale, default=None,
                     help=f"robot seconds per wall second (default: {VIRTUAL_SCALE:g} on the virtual "
                          "lab, a scale a loaded machine keeps faithful; 1 on a configured bus; give "
                          "the same value to hardware-sim)")
    p.add_argument("--seed", type=int, default=0,
                     help="seed of the agent (and of the virtual lab) (default: 0)")
    p.add_argument("--can-log", metavar="FILE",
                     help="record every frame received and sent, at robot time: with can.Logger "
                          "(.log, .asc, .blf, .trc mark the sent ones; .csv cannot) or as .mcap")
    p.add_argument("--decision-log", metavar="FILE",
                     help="write every step to this SQLite decision log, as maggied does")
    p.add_argument("--initial-tables", metavar="FILE.npz",
                     help="start from these tables (from 'maggie train'; this scenario's structure)")
    p.set_defaults(func=run)


@dataclass(frozen=True)
class BusChoice:
    """Which bus ``maggie run`` drives: a configured one (the command line's, or python-can's
    configuration) or the emulated lab's virtual bus; where it was named."""

    configured: bool
    named: dict[str, Any]          # -i/-c/-b as given
    found: dict[str, Any]          # python-can's configuration, where it names a bus
    source: str                    # ... which file or variable
    ignored: str                   # a note: a configured bus --bus virtual leaves unused

    def described(self) -> str:
        from maggie_hw.assembly.buses import describe_bus
        return describe_bus({**self.found, **self.named})


def choose_bus(args: argparse.Namespace, prior: Any) -> BusChoice:
    """The bus the options and python-can's configuration name; ConfigError for a choice
    that does not hold together (a configured bus with --prior or --lockstep, say)."""
    from maggie_hw.assembly.buses import describe_bus, python_can_configuration
    named = {k: v for k, v in {"interface": args.interface, "channel": args.channel,
                               "bitrate": args.bitrate}.items() if v}
    if args.bus == "virtual" and named:
        raise ConfigError("--bus virtual emulates its own boards; -i/-c/-b name a configured bus")
    found, source = ({}, "") if named else python_can_configuration()
    if args.bus == "config" and not (named or found):
        raise ConfigError("--bus config: python-can's configuration names no interface (no "
                          "CAN_INTERFACE in the environment, no interface in the [default] section "
                          "of ~/can.conf or /etc/can.conf); -i/-c name one on the command line")
    ignored = f"; --bus virtual: {describe_bus(found)} from {source} is not used" \
        if args.bus == "virtual" and found else ""
    if args.bus == "virtual":
        found, source = {}, ""
    configured = bool(named or found)
    if configured and (prior is not None or args.lockstep):
        raise ConfigError(f"{'--prior' if prior is not None else '--lockstep'} goes with the virtual lab: "
                          "on a configured bus the world is the real one, in real time, and the robot "
                          "is told --scenario")
    return BusChoice(configured, named, found, source, ignored)


def say_where(args: argparse.Namespace, bus: BusChoice, world: Any, prior: Any, scale: float) -> None:
    """The run's first line, on stderr: the bus first, always — nobody should believe they
    drive the robot while in the simulator."""
    if bus.configured:
        which = bus.described() or "python-can's configuration"
        origin = "the command line" if bus.named else (bus.source or "python-can's configuration")
        print(f"maggie run: the robot's bus, {which} (from {origin}), time scale {scale:g}",
              file=sys.stderr, flush=True)
        return
    timing = f"time scale {scale:g}"
    if args.lockstep:
        timing = "in lockstep (one discrete-event clock" + (
            f"; --time-scale {scale:g}: the boards' bus time runs {scale:g} times slower than robot "
            "time, the run's length is the CPU's)" if args.time_scale else ")")
    told_note = "" if prior is None else f", the robot told {prior.name}"
    why = bus.ignored or ("; no CAN interface is configured: -i/-c, CAN_INTERFACE/CAN_CHANNEL or "
                          "can.conf name a real one")
    print(f"maggie run: the emulated lab on an in-process virtual bus ({world.name}{told_note}), "
          f"{timing}{why}", file=sys.stderr, flush=True)


def run(args: argparse.Namespace) -> int:
    from maggie_hw.clock import Clock, ManualClock, ScaledClock, make_clock
    from maggie_hw.loop.experiment import told_of

    world, prior = world_and_prior(args)
    told = told_of(world, prior)        # the prior has the world's structure, then the boards
    check_boards(world, told)           # carry both: before a line says it runs, or a file is written
    if args.initial_tables:
        _check_initial_tables(args.initial_tables, told, [args.policy])
    bus = choose_bus(args, prior)
    scale = args.time_scale or (1.0 if bus.configured else VIRTUAL_SCALE)
    say_where(args, bus, world, prior, scale)
    clock: Clock = ManualClock(scale=scale) if args.lockstep else \
        make_clock(scale) if bus.configured else ScaledClock(scale)
    start = time.perf_counter()
    lived = live(args, bus, world, prior, told, clock, scale)
    return account(args, bus, world, prior, told, scale, lived, time.perf_counter() - start)


@dataclass
class Lived:
    """What a run on the bus gave: the protocol's result and what the robot saw on the way."""

    result: Any
    drops: dict[str, int]
    lag: dict[str, Any]
    unexpected: list[dict[str, Any]]
    reopens: int
    swaps: int | None              # model-based's plans swapped in (None: no planning process)


def live(args: argparse.Namespace, bus: BusChoice, world: Any, prior: Any, told: Any, clock: Any,
         scale: float) -> Lived:
    """The protocol on the robot: the bus opened (kept and reopened if configured), a frame
    log, progress, the decision log and model-based's planning process around it."""
    import contextlib

    import can

    from maggie_hw.assembly.buses import parse_bus_options
    from maggie_hw.assembly.frame_log import open_frame_log
    from maggie_hw.assembly.link import UP, LinkChange
    from maggie_hw.assembly.session import assemble_robot
    from maggie_hw.loop.experiment import run_protocol
    from maggie_hw.planning.background import OnlinePlanning
    from maggie_hw.runs.registry import policy_factory
    from maggie_hw.ui.progress import RunProgress

    hours = _phase_hours(args)
    total_s = 3600.0 * sum((hours or {}).get(p, getattr(told.personality, p).hours)
                           for p in ("explore", "exploit"))
    options = parse_bus_options(args.bus_option)
    with contextlib.ExitStack() as stack:
        named = {"interface": args.interface, "channel": args.channel, "bitrate": args.bitrate}
        bus_options = {**options, **named} if bus.configured else None
        listeners: list[can.Listener] = []
        frame_log = None
        if args.can_log:
            # the notifier stops its listeners, the logger among them: no stop of our own
            frame_log = open_frame_log(args.can_log, clock.now)
            listeners.append(frame_log)
        reopens = 0

        def bus_changed(change: LinkChange) -> None:
            nonlocal reopens
            reopens += change.state == UP
            print(f"maggie run: {change.message}", file=sys.stderr, flush=True)

        # a configured bus is kept: reopened when its reads keep failing, as maggied does
        env = stack.enter_context(assemble_robot(
            world, clock, args.seed, bus_options, keep_bus=bus.configured, listeners=listeners,
            on_change=bus_changed, sent_to=None if frame_log is None else frame_log.sent)).env
        if frame_log is not None:
            frame_log.bind(env.robot_time_at)
        progress = stack.enter_context(RunProgress(total_s, enabled=not args.quiet, label="robot-s"))
        on_step = _advance_in_robot_time(progress, world, with_phase=True)
        recorder = stack.enter_context(_StepRecorder(args.decision_log, world, args.policy)) \
            if args.decision_log else None
        online = None
        if args.policy == MODEL_BASED and not args.lockstep:
            # the world does not wait: planning in a process of its own, plans swapped in after a step
            online = OnlinePlanning(args.initial_tables)
            stack.callback(online.close)

        def on_step_logged(step: Any) -> None:
            # boards of their own (another process, the robot) may keep another time; the
            # virtual lab shares the robot's clock, where lateness is lag, warned about below
            problem = env.pace.problem(scale, env.drivers.monitor.boards_scale) if bus.configured else None
            if problem is not None:
                raise ConfigError(f"{problem}: give hardware-sim and maggie run the same --time-scale")
            on_step(step)
            for surprise in env.surprises.take_new():
                print(f"maggie run: the world did what the scenario says it cannot: {surprise}",
                      file=sys.stderr, flush=True)
            if recorder is not None:
                recorder.record(step)
            if online is not None:
                online.swap()

        policy = online.factory if online is not None else policy_factory(args.policy, args.initial_tables)
        result = run_protocol(world, policy, args.seed, env, hours=hours, on_step=on_step_logged,
                              prior=prior)
        return Lived(result, env.drivers.drops.snapshot(), env.lag.report(scale), env.surprises.report(),
                     reopens, None if online is None else online.swaps)


def account(args: argparse.Namespace, bus: BusChoice, world: Any, prior: Any, told: Any, scale: float,
            lived: Lived, wall: float) -> int:
    """The run's account: the phases' table (or its JSON) with the bus, the lag, the frames
    dropped and the surprises; a warning when the lag distorts the results."""
    from maggie_hw.loop.summary import report
    from maggie_hw.ui.tables import print_phase_table, print_surprises

    out = report(world, {args.policy: [lived.result]})
    out["bus"] = "virtual" if not bus.configured else bus.described() or "configured"
    out["time_scale"] = scale
    out["lockstep"] = args.lockstep
    if prior is not None:
        out["prior"] = prior.name
    if lived.swaps is not None:
        out["plans_swapped_in"] = lived.swaps
    drops, lag, unexpected, reopens = lived.drops, lived.lag, lived.unexpected, lived.reopens
    out["dropped_frames"] = drops
    out["unexpected"] = unexpected
    out["bus_reopens"] = reopens
    out["lag"] = lag
    if lag["distorting"]:
        print(f"maggie run: warning: each skill ended {lag['robot_s']:.2f} robot-s late on average "
              f"({100 * lag['fraction']:.1f} % of a skill; {lag['wall_ms']:.2f} ms of wall time for the "
              f"decision, the update and the frames' round trip): at time scale {scale:g} the results "
              f"are distorted; about {faithful_scale(scale, lag['fraction']):g} or less is faithful",
              file=sys.stderr)

    def table() -> None:
        robot_h = sum(ph["hours"] for ph in out["results"][0]["phases"].values())
        print_phase_table(out, title=f"scenario {world.name} on the {out['bus']} bus: "
                                     f"{robot_h:.1f} robot-hours in {wall:.1f} s "
                                     f"({'in lockstep' if args.lockstep else f'time scale {scale:g}'}); "
                                     f"skills end {lag['robot_s']:.2f} robot-s late "
                                     f"({100 * lag['fraction']:.2f} % of a skill); "
                                     f"dropped frames: {drops or 'none'}"
                                     + (f"; bus reopened {reopens} time{'s' * (reopens != 1)}"
                                        if reopens else ""))
        if unexpected:
            print_surprises(unexpected, told.name)
    return show(out, args.json, table)


VIRTUAL_SCALE = 300.0          # the virtual lab's default: skills end < 1 % late on a loaded machine


def faithful_scale(scale: float, fraction: float) -> float:
    """The time scale at which the same wall-time lag would be 1 % of a skill, rounded down."""
    if fraction <= 0:
        return scale
    target = scale * 0.01 / fraction
    magnitude = 10 ** math.floor(math.log10(target))
    return math.floor(target / magnitude) * magnitude

