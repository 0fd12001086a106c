"""``maggie hardware-sim``: the emulated boards of a wired world, as a process of their own."""

from __future__ import annotations

import argparse
import sys

from maggie_hw.cli.options import _add_scenario, _time_scale
from maggie_hw.errors import ConfigError


def add_to(sub: argparse._SubParsersAction) -> None:
    hw = sub.add_parser(
        "hardware-sim", help="serve a world's emulated boards (slcan on a pty, or any bus)",
        description="Play the robot's hardware — base, battery board, IR board around the simulated "
                    "world (the lab, or any scenario with a [wiring]: its places, codes and readings "
                    "are the boards') — until stopped (Ctrl-C or SIGTERM). With --slcan an slcan "
                    "USB-CAN adapter is emulated on a pseudo-terminal whose path is printed on "
                    "stdout; the robot opens it with python-can's slcan interface; SIGUSR1 makes "
                    "that adapter send "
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
                    help="seed of the world, for its random events (default: 0)")
    hw.set_defaults(func=run)


UDP_GROUP = "239.74.163.2"      # python-can's default IPv4 group of its udp_multicast interface


def bus_place(bus: object, interface: str | None, channel: str | None) -> str:
    """Where the boards are, as a second process would name it (``channel_info`` is
    "unknown" for some interfaces)."""
    info = str(getattr(bus, "channel_info", "") or "")
    if info and info != "unknown":
        return info
    named = " ".join(x for x in (interface, channel) if x)
    return named or f"{type(bus).__name__}"


def run(args: argparse.Namespace) -> int:
    import contextlib
    import signal
    import threading

    import can
    from can.interfaces.virtual import VirtualBus

    from maggie_hw.assembly.buses import open_configured_bus
    from maggie_hw.assembly.virtual import lab_boards, virtual_channel
    from maggie_hw.clock import make_clock
    from maggie_hw.scenario import load_scenario
    from maggie_hw.sim.slcan_pty import SlcanPtyAdapter

    if args.slcan and (args.interface or args.channel):
        raise ConfigError("hardware-sim: --slcan emulates its own adapter on a pty; -i/-c name a "
                          "python-can bus to serve instead: give one or the other")
    scenario = load_scenario(args.scenario)
    clock = make_clock(args.time_scale)
    stop = threading.Event()
    noise = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    signal.signal(signal.SIGUSR1, lambda *_: noise.set())
    with contextlib.ExitStack() as stack:
        adapter = None
        if args.slcan:
            # the boards on a virtual channel; the adapter bridges its other end to a pty
            channel = virtual_channel()
            board_bus = stack.enter_context(can.Bus(interface="virtual", channel=channel))
            adapter_bus = stack.enter_context(can.Bus(interface="virtual", channel=channel))
            adapter = SlcanPtyAdapter(adapter_bus)
            stack.callback(adapter.stop_bridge)
            stack.callback(clock.notifier(adapter_bus, [adapter]).stop)
            adapter.start_bridge()
        else:
            board_bus = stack.enter_context(open_configured_bus(args.interface, args.channel))
            if isinstance(board_bus, VirtualBus):
                raise ConfigError("hardware-sim: python-can's virtual bus lives inside one process: "
                                  "no other process could reach these boards. For a robot in "
                                  "another process: --slcan (a pty), or -i udp_multicast -c "
                                  f"{UDP_GROUP} (python-can's bus between processes of one host)")
        stack.enter_context(lab_boards(board_bus, scenario, clock, args.seed))
        where = adapter.path if adapter else bus_place(board_bus, args.interface, args.channel)
        print(where, flush=True)
        print(f"maggie hardware-sim: {scenario.name}'s boards on {where} (time scale {args.time_scale:g}); "
              "Ctrl-C to stop", file=sys.stderr, flush=True)
        while not stop.wait(0.05):
            if noise.is_set() and adapter is not None:
                noise.clear()
                when = "sent to the robot" if adapter.line_noise() else \
                    "held until the robot opens the channel"
                print(f"maggie hardware-sim: one byte of line noise (0xFF) {when}",
                      file=sys.stderr, flush=True)
    return 0
