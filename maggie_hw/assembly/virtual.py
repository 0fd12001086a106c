"""The lab's emulated boards on a fresh in-process virtual bus channel.

The world inside is seeded as ``maggie simulate`` seeds it, so the same seed gives the
same CD lengths on both paths. The boards' notifier comes from the clock: a ``can.Notifier``
on a real or scaled clock, the manual clock's own dispatch on a manual one.
"""

from __future__ import annotations

import contextlib
import uuid
from collections.abc import Iterator
from dataclasses import dataclass

import can
import numpy as np

from maggie_hw.clock import Clock
from maggie_hw.codec import Codec
from maggie_hw.scenario.model import Scenario
from maggie_hw.sim.hardware import EmulatedBoards
from maggie_hw.sim.world import World
from maggie_hw.vocabulary import seeds_for


@dataclass
class VirtualLab:
    channel: str
    bus: can.BusABC                # the boards' end
    robot_bus: can.BusABC          # the robot's end, for its drivers
    hardware: EmulatedBoards


def virtual_channel() -> str:
    """A fresh in-process channel's name. It ends in letters: frame loggers (BLF, ASC) read a
    trailing number as the channel number, and a random hex tail of digits overflowed BLF's
    16-bit channel field."""
    return f"maggie-{uuid.uuid4().hex[:8]}-lab"


@contextlib.contextmanager
def lab_boards(bus: can.BusABC, scenario: Scenario, clock: Clock, seed: int) -> Iterator[EmulatedBoards]:
    """The lab's emulated boards on ``bus`` (any bus: a virtual channel's end, the CAN side of
    an emulated slcan adapter, a configured one), around a world seeded as ``maggie
    simulate`` seeds it; started, then stopped on the way out. The bus stays the caller's."""
    world_seed, _ = seeds_for(seed)
    world = World(scenario, np.random.default_rng(world_seed))
    hardware = EmulatedBoards(bus, Codec(), clock, world)   # a world the boards cannot render raises
    notifier = clock.notifier(bus, [hardware.listener])
    hardware.start_hardware()
    try:
        yield hardware
    finally:
        hardware.stop_hardware()
        notifier.stop()


@contextlib.contextmanager
def open_virtual_lab(scenario: Scenario, clock: Clock, seed: int) -> Iterator[VirtualLab]:
    """Open both ends of a fresh channel, then start the boards (so the robot's end hears
    their boot-up); on the way out stop them and shut both ends."""
    channel = virtual_channel()
    bus = can.Bus(interface="virtual", channel=channel)
    robot_bus = can.Bus(interface="virtual", channel=channel)
    try:
        with lab_boards(bus, scenario, clock, seed) as hardware:
            yield VirtualLab(channel, bus, robot_bus, hardware)
    finally:
        robot_bus.shutdown()
        bus.shutdown()
