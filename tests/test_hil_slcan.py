"""Hardware in the loop across processes: ``maggie hardware-sim --slcan`` plays the boards in
a second process behind an emulated slcan adapter on a pty; the robot opens the pty with
python-can's own slcan interface."""

import signal
import subprocess
import sys

import can
import numpy as np
import pytest

from maggie_hw.clock import ScaledClock
from maggie_hw.robot.session import robot_on_bus
from maggie_hw.sim.experiment import run_protocol

SCALE = 1500
FUN = 2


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
        proc.wait(timeout=10)


def test_learning_session_over_slcan_with_the_boards_in_another_process(lab, hardware_process):
    proc, path = hardware_process
    clock = ScaledClock(SCALE)
    bus = can.Bus(interface="slcan", channel=path, bitrate=1_000_000, sleep_after_open=0)
    try:
        with robot_on_bus(lab, bus, clock) as env:
            result = run_protocol(lab, "oql", 0, env=env, hours={"explore": 3.0, "exploit": 0.0})
            drops = env.drivers.drops.snapshot()
    finally:
        bus.shutdown()
    agent = result.agent
    assert result.phases["explore"].decisions > 100
    feasible = lambda s: agent.layout.feasible(s)
    chain = []
    for states in ((0, 1, 1), (1, 1, 0), (2, 0, 0)):
        f = feasible(states)
        chain.append(lab.actions[f[int(np.argmax(agent.policy.values(FUN, states, f)))]].name)
    assert chain == ["go_to_player", "play", "dance"]
    assert drops == {}
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(timeout=10) == 0                      # it stops cleanly when told
