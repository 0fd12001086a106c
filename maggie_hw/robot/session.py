"""A whole robot session on a CAN bus: drivers, robot adapter, the protocol runner.

``open_virtual_lab`` starts the emulated boards on an in-process virtual bus (the default
of ``maggie run``); any other bus comes from python-can's configuration. The session owns
the Notifier of the robot's bus (one per bus) and shuts everything down on the way out.
"""

from __future__ import annotations

import contextlib
import uuid
from dataclasses import dataclass
from typing import Iterator

import can
import numpy as np

from maggie_hw.clock import Clock
from maggie_hw.protocol import Codec
from maggie_hw.robot.env import RobotEnv
from maggie_hw.robot.stack import RobotDrivers
from maggie_hw.scenario.model import Scenario
from maggie_hw.sim.experiment import RunResult, StepHook, run_protocol, seeds_for
from maggie_hw.sim.hardware import LabHardware
from maggie_hw.sim.world import World


@dataclass
class VirtualLab:
    channel: str
    bus: can.BusABC
    notifier: can.Notifier
    hardware: LabHardware


@contextlib.contextmanager
def open_virtual_lab(scenario: Scenario, clock: Clock, seed: int,
                     channel: str | None = None) -> Iterator[VirtualLab]:
    """The lab's emulated boards on a fresh in-process virtual channel, world seeded as
    ``maggie simulate`` seeds it."""
    channel = channel or f"maggie-{uuid.uuid4().hex[:8]}"
    bus = can.Bus(interface="virtual", channel=channel)
    world_seed, _ = seeds_for(seed)
    world = World(scenario, np.random.default_rng(world_seed))
    hardware = LabHardware(bus, Codec(), clock, world)
    notifier = can.Notifier(bus, [hardware.listener])
    hardware.start_hardware()
    try:
        yield VirtualLab(channel, bus, notifier, hardware)
    finally:
        hardware.stop_hardware()
        notifier.stop()
        bus.shutdown()


@contextlib.contextmanager
def robot_on_bus(scenario: Scenario, bus: can.BusABC, clock: Clock,
                 extra_listeners: list[can.Listener] | None = None) -> Iterator[RobotEnv]:
    """The robot's drivers and adapter on ``bus`` (which the caller opened and will shut)."""
    drivers = RobotDrivers(bus, clock)
    notifier = can.Notifier(bus, drivers.listeners + list(extra_listeners or []))
    env = RobotEnv(scenario, drivers, clock)
    try:
        yield env
    finally:
        env.close()
        notifier.stop()


def run_on_virtual_lab(scenario: Scenario, policy: str, seed: int, hours: dict[str, float] | None,
                       time_scale: float, on_step: StepHook | None = None) -> RunResult:
    """One protocol run through the whole stack against the emulated lab, time-scaled."""
    from maggie_hw.clock import ScaledClock

    from maggie_hw.buses import open_robot_bus

    clock = ScaledClock(time_scale)
    with contextlib.ExitStack() as stack:
        bus = open_robot_bus(stack, scenario, clock, seed, None)
        env = stack.enter_context(robot_on_bus(scenario, bus, clock))
        return run_protocol(scenario, policy, seed, env=env, hours=hours, on_step=on_step)
