"""Hardware in the loop across processes: ``maggie hardware-sim --slcan`` plays the boards in
a second process behind an emulated slcan adapter on a pty; the robot opens the pty with
python-can's own slcan interface."""

import signal
import subprocess
import sys

import can
import pytest

from maggie_hw.assembly.session import robot_on_bus
from maggie_hw.clock import ScaledClock
from maggie_hw.loop.experiment import run_protocol
from maggie_hw.runs.registry import policy_factory
from maggie_hw.vocabulary import OUTCOMES, SUCCEEDED

SCALE = 1000


@pytest.fixture
def hardware_process():
    proc = subprocess.Popen([sys.executable, "-m", "maggie_hw.cli", "hardware-sim", "--slcan",
                             "--time-scale", str(SCALE), "--seed", "0"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        path = proc.stdout.readline().strip()
        assert path.startswith("/dev/"), proc.stderr.read()
        yield proc, path
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=30)


def test_learning_session_over_slcan_with_the_boards_in_another_process(lab, hardware_process):
    """Outcomes only: the session runs, its skills mostly succeed, nothing is dropped, and the
    hardware process stops cleanly when told."""
    proc, path = hardware_process
    clock = ScaledClock(SCALE)
    steps = []
    bus = can.Bus(interface="slcan", channel=path, bitrate=1_000_000, sleep_after_open=0)
    try:
        with robot_on_bus(lab, bus, clock) as env:
            result = run_protocol(lab, policy_factory("oql"), 0, env, hours={"explore": 1.0, "exploit": 0.0},
                                  on_step=steps.append)
            drops = env.drivers.drops.snapshot()
    finally:
        bus.shutdown()
    assert result.phases["explore"].decisions > 30
    assert all(s.status in OUTCOMES for s in steps)
    assert sum(s.status == SUCCEEDED for s in steps) > len(steps) / 2
    assert drops == {}
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(timeout=30) == 0                      # it stops cleanly when told
