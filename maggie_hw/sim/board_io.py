"""The emulated boards' edges: the PC's commands taken off the bus, what of a world the
boards can render, the faults injected into them, and the garbage frames they send when
told to.

What the world makes vary the boards render as they would: a navigation that takes longer,
one that fails by itself (the base reports it failed), a code the player misses (the IR
board emitted it; nothing happens). A wait is the robot's own timer, and a play or a stop
lasts the robot's own time for hearing the music change: variation the boards cannot render
there is refused when the boards are built (``check_renderable``). Faults can be injected
while they run: silence a board, refuse or ignore commands, fail the next navigation, stall
charging, send garbage frames.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import can
import numpy as np

from maggie_hw.codec import Codec, FrameRejected
from maggie_hw.errors import ConfigError
from maggie_hw.scenario.model import Scenario
from maggie_hw.wiring import IrCode, Wait, Wiring

COMMANDS = ("PC_Heartbeat", "NMT_Command", "BASE_Command", "IR_Send")
READING = 0.01                    # resolution of BATTERY_Status.Level, %
READING_SLACK = 1e-11             # %: a level this close under a reading's step reads as the step


def battery_reading(level: float) -> float:
    """What the battery board reports for ``level``: floored to its 0.01 % resolution."""
    return math.floor((level + READING_SLACK) * 100.0) / 100.0


@dataclass
class Faults:
    """Injected faults; set fields while the hardware runs."""

    silent: set[str] = field(default_factory=set)         # boards that send nothing at all
    refuse: set[str] = field(default_factory=set)         # boards that refuse every command
    deaf: set[str] = field(default_factory=set)           # boards that ignore commands, still beating
    fail_next_navigation: bool = False
    lose_next_navigation: bool = False                    # a go-to accepted, then moving for ever
    stall_charging: bool = False
    faulty: set[str] = field(default_factory=set)         # boards whose heartbeat reports a fault


class CommandListener(can.Listener):
    """Decodes what the PC sends (``COMMANDS``) for ``on_command``; anything else on the bus is
    not the boards' business, and a frame that does not decode is dropped, as a board would."""

    def __init__(self, codec: Codec, on_command: Callable[[str, dict[str, Any]], None]) -> None:
        self.codec, self.on_command = codec, on_command
        self.ids = {codec.frame_id(n): n for n in COMMANDS}

    def on_message_received(self, msg: can.Message) -> None:
        name = self.ids.get(msg.arbitration_id)
        if name is None:
            return
        try:
            _, values = self.codec.decode(msg)
        except FrameRejected:
            return
        self.on_command(name, values)

    def on_error(self, exc: Exception) -> None:
        pass


def garbage_frames(codec: Codec, rng: np.random.Generator, n: int) -> list[can.Message]:
    """``n`` frames the robot must count and drop: unknown ids, wrong lengths, bad values."""
    out = []
    for i in range(n):
        kind = i % 4
        if kind == 0:
            msg = can.Message(arbitration_id=int(rng.integers(0x300, 0x400)),   # no frame of ours
                              data=bytes(rng.integers(0, 256, 8, dtype=np.uint8)), is_extended_id=False)
        elif kind == 1:
            msg = can.Message(arbitration_id=codec.frame_id("BATTERY_Status"), data=bytes(3),
                              is_extended_id=False)
        elif kind == 2:       # level 655.35 %
            msg = can.Message(arbitration_id=codec.frame_id("BATTERY_Status"), data=b"\xff\xff" + bytes(6),
                              is_extended_id=False)
        else:                 # an undefined navigation state
            msg = can.Message(arbitration_id=codec.frame_id("BASE_Status"), data=bytes([200, 0, 0, 0]),
                              is_extended_id=False)
        out.append(msg)
    return out


def check_renderable(wiring: Wiring, scenario: Scenario) -> None:
    """Refuse what the boards cannot render: a wait varying (it is the robot's own timer), a
    play or a stop whose length varies or drifts (its length is the robot's time for hearing
    the music change); a code the player misses is fine."""
    worlds = [scenario, *(d.numbers for d in scenario.drift)]
    for a in scenario.actions:
        kind = wiring.skills[a.index]
        if not isinstance(kind, (Wait, IrCode)):
            continue
        for numbers in worlds:
            b = numbers.actions[a.index]
            v = b.variation
            varies = v.any if isinstance(kind, Wait) else (v.spread > 0 or v.rate_spread > 0)
            if varies or b.duration_s != a.duration_s:
                if isinstance(kind, Wait):
                    why = "is a wait, the robot's own timer: the boards cannot make it vary or drift"
                else:
                    why = ("lasts the robot's own time for hearing the music change: the boards cannot "
                           "make it vary or drift (a code the player misses they can: "
                           "variation.failure_probability)")
                raise ConfigError(f"scenario {scenario.name!r}: {a.name!r} {why}")
            if isinstance(kind, IrCode) and v.failure_probability > 0 and \
                    v.failure_s != b.duration_s + kind.patience_s:
                raise ConfigError(
                    f"scenario {scenario.name!r}: {a.name!r}: the robot notices a code the player "
                    f"missed at its deadline, {kind.patience_s:g} s after its {b.duration_s:g} s: "
                    f"variation.failure_s must be {b.duration_s + kind.patience_s:g}")
