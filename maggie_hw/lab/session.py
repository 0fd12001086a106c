"""The robot's stack on a bus: drivers, their notifier and the robot adapter, then shut down.

``robot_on_bus`` is handed a bus the caller opened (any ``can.BusABC``) and owns the one
notifier of that bus; ``run_on_virtual_lab`` is one whole protocol run through the stack
against the emulated lab.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator

import can

from maggie_hw.clock import Clock, ScaledClock
from maggie_hw.lab.buses import open_robot_bus
from maggie_hw.lab.link import BusLink, BusOpener, LinkChange
from maggie_hw.loop.protocol import RunResult, run_protocol
from maggie_hw.loop.step import StepHook
from maggie_hw.robot.env import RobotEnv
from maggie_hw.robot.stack import RobotDrivers
from maggie_hw.scenario.model import Scenario
from maggie_hw.wiring import LAB_WIRING, Wiring


@contextlib.contextmanager
def robot_on_bus(scenario: Scenario, bus: can.BusABC, clock: Clock, wiring: Wiring = LAB_WIRING,
                 extra_listeners: list[can.Listener] | None = None,
                 reopen: BusOpener | None = None,
                 on_change: Callable[[LinkChange], None] | None = None) -> Iterator[RobotEnv]:
    """The robot's drivers and adapter on ``bus`` (which the caller opened and will shut).

    With ``reopen`` the bus is kept by a :class:`~maggie_hw.lab.link.BusLink`: when its reads
    keep failing (one byte of line noise wedges python-can's slcan reader) it is closed and
    opened again with ``reopen``, polled as the robot pumps its events; ``on_change`` hears
    each step of that. The link shuts a bus it takes down, and the last one (python-can's
    shutdown is idempotent: the caller's shutdown of ``bus`` does no harm)."""
    drivers = RobotDrivers(bus, clock)
    env = RobotEnv(scenario, drivers, clock, wiring)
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
        yield env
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
    with contextlib.ExitStack() as stack:
        bus = open_robot_bus(stack, scenario, clock, seed, None)
        env = stack.enter_context(robot_on_bus(scenario, bus, clock))
        return run_protocol(scenario, policy, seed, env, hours=hours, on_step=on_step)
