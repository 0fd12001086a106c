"""Shared fixtures: the bundled lab, the glass scenario, and variants built from text."""

from __future__ import annotations

import signal
from importlib import resources
from pathlib import Path

import pytest

from maggie_hw import logs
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


@pytest.fixture(autouse=True)
def service_logs() -> None:
    """The package's log lines as ``maggied`` writes them (the ``maggie`` command's own tests
    set up "maggie", as its main does), on whatever stdout and stderr the test captures."""
    logs.setup("maggied")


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

from maggie_hw.assembly.session import robot_on_bus  # noqa: E402
from maggie_hw.assembly.virtual import open_virtual_lab  # noqa: E402
from maggie_hw.clock import Clock, ManualClock, ScaledClock  # noqa: E402


@contextlib.contextmanager
def lab_on_clock(scenario, clock: Clock, seed: int = 0, sniff: list | None = None):
    """The robot stack on a virtual bus against the emulated lab; yields (env, hardware).

    With ``sniff`` a list, a third bus on the channel records every frame on the wire."""
    with open_virtual_lab(scenario, clock, seed) as lab:
        bus = lab.robot_bus
        sniffer = notifier = None
        if sniff is not None:
            sniffer = can.Bus(interface="virtual", channel=lab.channel)
            notifier = clock.notifier(sniffer, [_Recorder(sniff)])
        try:
            with robot_on_bus(scenario, bus, clock) as env:
                env.reset()
                yield env, lab.hardware
        finally:
            if notifier is not None:
                notifier.stop()
                sniffer.shutdown()


def manual_lab(scenario, seed: int = 0, scale: float = 1.0, sniff: list | None = None):
    """The stack on a manual clock: one discrete-event schedule, exact and machine-independent."""
    return lab_on_clock(scenario, ManualClock(scale=scale), seed, sniff)


def hil(scenario, scale: float, seed: int = 0, sniff: list | None = None):
    """The stack time-scaled on real threads (smoke tests: outcomes, never timings)."""
    return lab_on_clock(scenario, ScaledClock(scale), seed, sniff)


class _Recorder(can.Listener):
    def __init__(self, out: list) -> None:
        self.out = out

    def on_message_received(self, msg: can.Message) -> None:
        self.out.append(msg)


class Done:
    """What a run of ``maggied`` in this process left: its exit status and its output."""

    def __init__(self, returncode: int, stderr: str, stdout: str) -> None:
        self.returncode, self.stderr, self.stdout = returncode, stderr, stdout


@pytest.fixture
def maggied(capsys):
    """``maggied ARGS`` in this process (its signal handlers put back afterwards)."""
    from maggie_hw.service.maggied import main

    saved = {sig: signal.getsignal(sig) for sig in (signal.SIGTERM, signal.SIGINT)}

    def run(*argv):
        capsys.readouterr()
        try:
            rc = main([str(a) for a in argv])
        finally:
            for sig, handler in saved.items():
                signal.signal(sig, handler)
        out = capsys.readouterr()
        return Done(rc, out.err, out.out)
    return run


@pytest.fixture
def state(tmp_path):
    """(configuration, state directory) of maggied after a short, clean run."""
    from service_helpers import run_to_end, write_config
    config = write_config(tmp_path)
    done = run_to_end(config, "--hours", "0.3")
    assert done.returncode == 0, done.stderr
    return config, tmp_path / "state"
