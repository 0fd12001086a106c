"""The robot's stack on a bus: drivers, their notifier and the robot adapter, then shut down.

``assemble_robot`` is the one way the robot is put together — by ``maggie run``, ``maggied``
and the tests' sessions alike: on the robot's end of a fresh virtual lab, or on the bus the
configuration names, kept (reopened when its reads keep failing) where asked. ``robot_on_bus``
is the same on a bus the caller opened (any ``can.BusABC``); ``run_on_virtual_lab`` is one
whole protocol run through the stack against the emulated lab.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

import can

from maggie_hw.assembly.buses import open_configured_bus, shut_quietly
from maggie_hw.assembly.frame_log import Sent, SentToo
from maggie_hw.assembly.link import BusLink, BusOpener, LinkChange
from maggie_hw.assembly.virtual import open_virtual_lab
from maggie_hw.clock import Clock, ScaledClock
from maggie_hw.loop.experiment import RunResult, run_protocol
from maggie_hw.loop.step import StepHook
from maggie_hw.robot.board_drivers import RobotDrivers
from maggie_hw.robot.env import RobotEnv
from maggie_hw.runs.registry import policy_factory
from maggie_hw.scenario.model import Scenario


@dataclass
class Robot:
    """The robot on its bus: the adapter the decisions use, and the link that keeps a bus
    it may reopen (None when the bus is not kept)."""
    env: RobotEnv
    link: BusLink | None = None


@contextlib.contextmanager
def assemble_robot(world: Scenario, clock: Clock, seed: int, bus: dict[str, Any] | None, *,
                   keep_bus: bool,
                   listeners: list[can.Listener] | None = None,
                   on_change: Callable[[LinkChange], None] | None = None,
                   sent_to: Sent | None = None) -> Iterator[Robot]:
    """The robot on the configured bus (``bus``: can.Bus's keyword arguments) or, with None,
    on the robot's end of a fresh virtual lab whose emulated boards live in ``world`` (seeded
    by ``seed``); everything is stopped and shut on the way out. ``keep_bus``: a BusLink
    reopens the bus when its reads keep failing (``on_change`` hears each step of it).
    ``sent_to``: told every frame the robot sends (a frame log), on any interface."""
    with contextlib.ExitStack() as stack:
        if bus is None:
            lab = stack.enter_context(open_virtual_lab(world, clock, seed))
            opened = lab.robot_bus

            def open_again() -> can.BusABC:
                return can.Bus(interface="virtual", channel=lab.channel)
        else:
            options = dict(bus)
            opened = open_configured_bus(**options)
            stack.callback(shut_quietly, opened)

            def open_again() -> can.BusABC:
                return open_configured_bus(**options)

        def telling(b: can.BusABC, owns: bool = True) -> can.BusABC:
            return b if sent_to is None else SentToo(b, sent_to, clock.now, owns)

        def reopen() -> can.BusABC:
            return telling(open_again())
        first = telling(opened, owns=False)         # ``opened`` is shut by whoever opened it
        if first is not opened:
            stack.callback(first.shutdown)          # after the robot (entered below) has stopped
        yield stack.enter_context(_robot(world, first, clock, listeners,
                                         reopen if keep_bus else None, on_change))


@contextlib.contextmanager
def robot_on_bus(scenario: Scenario, bus: can.BusABC, clock: Clock,
                 extra_listeners: list[can.Listener] | None = None) -> Iterator[RobotEnv]:
    """The robot's drivers and adapter on ``bus``, which the caller opened and will shut."""
    with _robot(scenario, bus, clock, extra_listeners, None, None) as robot:
        yield robot.env


@contextlib.contextmanager
def _robot(scenario: Scenario, bus: can.BusABC, clock: Clock,
           extra_listeners: list[can.Listener] | None, reopen: BusOpener | None,
           on_change: Callable[[LinkChange], None] | None) -> Iterator[Robot]:
    """With ``reopen`` the bus is kept by a :class:`~maggie_hw.assembly.link.BusLink`: when its
    reads keep failing (one byte of line noise wedges python-can's slcan reader) it is closed
    and opened again with ``reopen``, polled as the robot pumps its events. The link shuts a
    bus it takes down, and the last one (python-can's shutdown is idempotent: the caller's
    shutdown of ``bus`` does no harm)."""
    drivers = RobotDrivers(bus, clock)
    env = RobotEnv(scenario, drivers, clock)
    listeners = list(extra_listeners or [])
    link = None
    notifier = None
    if reopen is None:
        notifier = clock.notifier(bus, drivers.listeners + listeners)
    else:
        link = BusLink(drivers, clock, reopen, owns_bus=True, extra_listeners=listeners)

        def keep_bus() -> None:
            change = link.poll()
            if change is not None and on_change is not None:
                on_change(change)

        env.on_pump = keep_bus
    try:
        yield Robot(env, link)
    finally:
        env.close()
        if notifier is not None:
            notifier.stop()
        if link is not None:
            link.close()


def run_on_virtual_lab(scenario: Scenario, policy: str, seed: int, hours: dict[str, float] | None,
                       clock: Clock | float, on_step: StepHook | None = None) -> RunResult:
    """One protocol run through the whole stack against the emulated lab; ``clock`` is a
    clock or a time scale."""
    if not isinstance(clock, Clock):
        clock = ScaledClock(clock)
    with assemble_robot(scenario, clock, seed, None, keep_bus=False) as robot:
        return run_protocol(scenario, policy_factory(policy), seed, robot.env, hours=hours, on_step=on_step)
