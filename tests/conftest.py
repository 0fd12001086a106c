"""Shared fixtures: the bundled lab, the glass scenario, and variants built from text."""

from __future__ import annotations

from importlib import resources
from pathlib import Path

import pytest

from maggie_hw.scenario import Scenario, load_scenario, parse_scenario

HERE = Path(__file__).parent
GLASS = HERE / "scenarios" / "glass.toml"


def lab_text() -> str:
    return (resources.files("maggie_hw") / "scenarios" / "lab.toml").read_text()


def lab_variant(*replacements: tuple[str, str]) -> Scenario:
    """The lab with exact text replacements (each must match), e.g. a CD that never ends."""
    text = lab_text()
    for old, new in replacements:
        assert old in text, old
        text = text.replace(old, new)
    return parse_scenario(text, source="<lab variant>")


@pytest.fixture(scope="session")
def lab() -> Scenario:
    return load_scenario("lab")


@pytest.fixture(scope="session")
def lab_no_cd_end() -> Scenario:
    """The lab whose CD never ends by itself: deterministic worlds for exact checks."""
    return lab_variant(("mean_s = 1200", "mean_s = 1e15"))


@pytest.fixture(scope="session")
def glass() -> Scenario:
    return load_scenario(GLASS)


# -- hardware in the loop ------------------------------------------------------------------
import contextlib  # noqa: E402

import can  # noqa: E402

from maggie_hw.clock import ScaledClock  # noqa: E402
from maggie_hw.robot.session import open_virtual_lab, robot_on_bus  # noqa: E402


@contextlib.contextmanager
def hil(scenario, scale: float, seed: int = 0, sniff: list | None = None):
    """The robot stack on a virtual bus against the emulated lab; yields (env, hardware).

    With ``sniff`` a list, a third bus on the channel records every frame on the wire."""
    clock = ScaledClock(scale)
    with open_virtual_lab(scenario, clock, seed) as lab:
        bus = can.Bus(interface="virtual", channel=lab.channel)
        sniffer = notifier = None
        if sniff is not None:
            sniffer = can.Bus(interface="virtual", channel=lab.channel)
            notifier = can.Notifier(sniffer, [sniff.append])
        try:
            with robot_on_bus(scenario, bus, clock) as env:
                env.reset()
                yield env, lab.hardware
        finally:
            if notifier is not None:
                notifier.stop()
                sniffer.shutdown()
            bus.shutdown()
