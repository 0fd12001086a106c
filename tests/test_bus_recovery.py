"""The robot survives its bus: reads that keep failing close the bus and open it again, with
backoff, and the boards come back; the emulated slcan adapter holds bounded input."""

import os
import select
import signal
import subprocess
import sys

import can
import pytest

from maggie_hw.assembly.link import DOWN, FIRST_BACKOFF_S, UP, BusLink
from maggie_hw.assembly.virtual import open_virtual_lab
from maggie_hw.clock import ManualClock
from maggie_hw.drivers.monitor import FAILING_READS
from maggie_hw.errors import HardwareUnavailable
from maggie_hw.robot.board_drivers import RobotDrivers
from maggie_hw.robot.env import RobotEnv
from maggie_hw.service.doors.control_client import request
from maggie_hw.sim.slcan_pty import MAX_LINE, SlcanPtyAdapter

from board_process import slcan_boards
from service_helpers import Daemon, wait_until, write_config


class WedgedBus(can.BusABC):
    """A bus whose reads fail for good once ``wedged`` — as python-can's slcan reader does
    after one undecodable byte — while sending still works."""

    def __init__(self, inner: can.BusABC) -> None:
        self.inner = inner
        self.wedged = False
        self.reads_failed = 0
        self.shut = False
        self.sent_when_shut = 0             # tries to send on it after it was shut
        super().__init__(channel="wedged")

    def send(self, msg, timeout=None):
        if self.shut:
            self.sent_when_shut += 1
        self.inner.send(msg, timeout)

    def _recv_internal(self, timeout):
        if self.wedged:
            self.reads_failed += 1
            raise can.CanOperationError("Could not read from serial device")
        return self.inner.recv(timeout), False

    def shutdown(self):
        self.shut = True
        self.inner.shutdown()
        super().shutdown()


def test_a_wedged_bus_is_reopened_with_backoff_and_the_boards_come_back(lab):
    clock = ManualClock()
    with open_virtual_lab(lab, clock, seed=1) as virtual:
        bus = WedgedBus(virtual.robot_bus)
        tries = []

        def reopen():
            tries.append(clock.bus_now())
            if len(tries) <= 2:
                raise HardwareUnavailable("adapter unplugged")
            return can.Bus(interface="virtual", channel=virtual.channel)

        drivers = RobotDrivers(bus, clock)
        link = BusLink(drivers, clock, reopen, owns_bus=False)
        env = RobotEnv(lab, drivers, clock)
        try:
            env.reset()
            bus.wedged = True
            changes, failed_when_closed = [], None
            while not changes or changes[-1].state == DOWN:
                env.pump(0.05)
                if (change := link.poll()) is not None:
                    changes.append(change)
                    if failed_when_closed is None:
                        failed_when_closed = bus.reads_failed
                assert clock.bus_now() < 60.0
            assert failed_when_closed >= FAILING_READS
            assert [c.state for c in changes] == [DOWN, DOWN, DOWN, UP]
            assert "reads keep failing" in changes[0].message and "Could not read" in changes[0].message
            # tried at once, then after 0.5 s, then after 1 s more: each at the first look after
            assert tries[1] - tries[0] == pytest.approx(FIRST_BACKOFF_S, abs=0.05 + 1e-9)
            assert tries[2] - tries[1] == pytest.approx(2 * FIRST_BACKOFF_S, abs=0.05 + 1e-9)
            assert tries[1] - tries[0] >= FIRST_BACKOFF_S and tries[2] - tries[1] >= 2 * FIRST_BACKOFF_S
            assert all(h == "lost" for h in env.health.values())  # 1.5 s without a heartbeat
            env.wait(1.0)
            assert all(h == "ready" for h in env.health.values()) and link.reopens == 1
            assert not drivers.monitor.failing and link.report()["state"] == UP
            obs, reward, _, _, info = env.step(lab.action_index("go_to_player"))
            assert info["status"] == "succeeded"                 # commands go out on the new bus
            assert bus.reads_failed == failed_when_closed        # the wedged bus is read no more
        finally:
            env.close()
            link.close()


def test_the_pc_heartbeat_stops_before_its_bus_is_shut(lab):
    """A bus the link owns is shut when it is taken down; the PC heartbeat task must have
    stopped sending on it first (on a real clock it is a thread of its own, and a send on a
    shut bus killed it with a traceback in the robot's journal), and it beats again on the
    reopened bus, without a boot-up."""
    clock = ManualClock()
    with open_virtual_lab(lab, clock, seed=1) as virtual:
        bus = WedgedBus(can.Bus(interface="virtual", channel=virtual.channel))
        tries = []

        def reopen():                               # the adapter is back after a second try
            tries.append(clock.bus_now())
            if len(tries) < 2:
                raise HardwareUnavailable("adapter unplugged")
            return can.Bus(interface="virtual", channel=virtual.channel)

        drivers = RobotDrivers(bus, clock)
        link = BusLink(drivers, clock, reopen, owns_bus=True)
        env = RobotEnv(lab, drivers, clock)
        watcher = can.Bus(interface="virtual", channel=virtual.channel)
        try:
            env.reset()
            assert drivers.pc.beating
            bus.wedged = True
            states = []
            while UP not in states:
                env.pump(0.05)
                if (change := link.poll()) is not None:
                    states.append(change.state)
                assert clock.bus_now() < 60.0
            assert states == [DOWN, DOWN, UP] and bus.shut and drivers.pc.beating
            assert bus.sent_when_shut == 0 and drivers.bus is not bus
            while watcher.recv(0) is not None:
                pass
            env.wait(1.0)
            beats = []
            while (msg := watcher.recv(0)) is not None:
                if msg.arbitration_id == drivers.codec.frame_id("PC_Heartbeat"):
                    beats.append(drivers.codec.decode(msg)[1]["NodeState"])
            assert beats and "boot_up" not in beats
        finally:
            watcher.shutdown()
            env.close()
            link.close()


def test_an_slcan_adapter_drops_a_line_without_cr_and_resynchronises():
    with can.Bus(interface="virtual", channel="adapter-test") as bus:
        adapter = SlcanPtyAdapter(bus)
        adapter.start_bridge()
        fd = os.open(adapter.path, os.O_RDWR | os.O_NOCTTY)
        try:
            junk = b"t1238" * (8 * 1024 * 1024 // 5)           # 8 MB and not one CR
            view = memoryview(junk)
            while view:
                view = view[os.write(fd, view):]
            os.write(fd, b"\rV\r")             # the CR ends the overlong line, then a command
            got = b""
            while b"V1013\r" not in got:
                ready, _, _ = select.select([fd], [], [], 30)
                assert ready, f"no version reply, got {got[-40:]!r}"
                got += os.read(fd, 4096)
            assert got == b"\aV1013\r" and adapter.overlong == 1
        finally:
            os.close(fd)
            adapter.stop_bridge()
    assert len("T1FFFFFFF8" + "00" * 8) <= MAX_LINE


def test_line_noise_on_the_adapter_is_survived_by_the_service(tmp_path):
    """One 0xFF from the adapter wedges python-can's slcan reader: the service reopens the
    bus, says so on stderr and on the socket, is never "running" while every board is lost,
    and runs again with the reopen counted."""
    d = None
    with slcan_boards(1) as (hw, path):
        try:
            config = write_config(tmp_path, hardware='"can"', time_scale="1")
            config.write_text(config.read_text() + f'[maggied.bus]\ninterface = "slcan"\n'
                              f'channel = "{path}"\nbitrate = 1000000\nsleep_after_open = 0\n')
            d = Daemon(config)
            d.wait_for("maggied: ready")
            sock = tmp_path / "ctl.sock"
            assert request(sock, {"cmd": "status"})["status"]["state"] == "running"
            hw.send_signal(signal.SIGUSR1)
            seen = []

            def recovered():
                st = request(sock, {"cmd": "status"}, timeout=10)["status"]
                seen.append(st)
                return st["bus"]["reopens"] >= 1 and st["state"] == "running"
            assert wait_until(recovered, timeout=120)
            # whatever moments the polls caught: never "running" without its boards (the outage
            # itself is forced, not caught, in the test after this one)
            assert not [st for st in seen if st["state"] == "running"
                        and any(h != "ready" for h in st["boards"].values())]
            assert d.terminate() == 0
            err = d.proc.stderr.read()
            assert "reads keep failing" in err and "bus reopened" in err
        finally:
            if d is not None and d.proc.poll() is None:
                d.kill()


def test_the_status_never_says_running_while_a_board_is_not_ready():
    from maggie_hw.service.core.holds import holds, service_state
    from maggie_hw.ui.console import status_line

    health = {"BASE": "lost", "BATTERY": "lost", "IR": "lost"}

    def state() -> tuple[str, str | None]:
        found = holds(None, None, True, None, health)
        return service_state(False, False, found, False, False), found[0].problem if found else None
    assert state() == ("waiting for boards", "boards not ready: BASE lost, BATTERY lost, IR lost")
    health["BASE"] = health["BATTERY"] = "ready"
    assert state()[0] == "waiting for boards"
    health["IR"] = "ready"
    assert state() == ("running", None)
    found = holds(None, None, True, None, {"BASE": "lost"})
    assert service_state(True, False, found, True, True) == "estop"          # the e-stop above all
    line = status_line({"state": "bus down", "problem": "bus down: reads failing (tries 2)",
                        "bus": {"reopens": 3}, "boards": {"BASE": "lost"}})
    assert "bus down: reads failing (tries 2)" in line and "bus reopened 3 times" in line


def test_line_noise_on_the_adapter_is_survived_by_maggie_run():
    """``maggie run`` over slcan died on one byte of line noise and reported success: exit 0,
    0.0 % secure, every step after it 'board BASE lost'. It keeps its bus as maggied does."""
    import json
    with slcan_boards(200) as (hw, path):
        run = subprocess.Popen([sys.executable, "-m", "maggie_hw.cli", "run", "-i", "slcan", "-c", path,
                                "--time-scale", "200", "--bus-option", "sleep_after_open=0",
                                "--explore-hours", "0.2", "--exploit-hours", "0.2", "--quiet", "--json"],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            first = run.stderr.readline()
            assert "the robot's bus, interface=slcan" in first, first
            hw.send_signal(signal.SIGUSR1)              # one 0xFF while the robot runs
            out, err = run.communicate(timeout=300)
        finally:
            if run.poll() is None:
                run.kill()
    assert run.returncode == 0, err
    assert "reads keep failing" in err and "bus reopened" in err and "Traceback" not in err
    result = json.loads(out)
    assert result["bus_reopens"] >= 1
    exploit = result["results"][0]["phases"]["exploit"]
    assert exploit["decisions"] > 0 and exploit["secure_fraction"] > 0.0


def test_a_skill_the_robots_own_failure_ended_is_not_learned_from(lab):
    """A board lost is the robot's failure, not the world's: no policy learns from the steps
    it failed (on the manual clock, through the whole stack)."""
    import numpy as np

    from maggie_hw.decision.agent import Agent
    from maggie_hw.loop.step import take_step

    from conftest import manual_lab

    with manual_lab(lab, seed=1) as (env, hardware):
        agent = Agent(lab, "oql", np.random.default_rng(0))
        obs = env.observation()
        for _ in range(10):
            obs = take_step(env, agent, obs).after
        hardware.silence("BASE")
        failed = []
        for _ in range(30):
            step = take_step(env, agent, obs)
            obs = step.after
            if step.reason == "board BASE lost":
                failed.append(step)
                assert step.update is None and step.info["infrastructure"] is True
        assert len(failed) >= 10


@pytest.mark.parametrize("boards, robot", [("1", "1000"), ("5000", "50"), ("100", "50")])
def test_boards_and_robot_on_different_time_scales_are_refused(boards, robot):
    """The boards at 1 and the robot at 1000 gave 25.4 % / 0.0 % secure, 7 decisions, exit 0
    and no warning; at 100 under 50 every go-to took 15.3 robot-s instead of 30 ("skills end
    0.02 robot-s late", exit 0): too close to its length for the skills to tell. The emulated
    boards say their time scale (SIM_Clock): the run stops at its first step, one line, exit 2."""
    said = f"the emulated boards run at time scale {boards}, the robot at {robot}"
    with slcan_boards(boards) as (_, path):
        done = subprocess.run([sys.executable, "-m", "maggie_hw.cli", "run", "-i", "slcan", "-c", path,
                               "--time-scale", robot, "--bus-option", "sleep_after_open=0",
                               "--hours", "2", "--quiet"], capture_output=True, text=True, timeout=280)
    assert done.returncode == 2, done.stderr
    err = [line for line in done.stderr.splitlines() if line.startswith("maggie: error")]
    assert len(err) == 1 and said in err[0] and "the same --time-scale" in err[0], done.stderr


def test_real_boards_say_no_time_scale_and_their_skills_lengths_tell_instead():
    """Real boards never send SIM_Clock: three fixed-length skills in a row that end in less
    than half their length (or three past their deadline, on a scaled robot) are the sign."""
    from maggie_hw.robot.timing import Pace

    pace = Pace()
    for _ in range(2):
        pace.add(60.0, 20.0, succeeded=True, deadline=False)
    assert pace.problem(1.0) is None                       # two are bad luck
    pace.add(60.0, 20.0, succeeded=True, deadline=False)
    assert "3 skills in a row ended early (the last, of 60 s, in 20 robot-s)" in pace.problem(1.0)
    late = Pace()
    for _ in range(3):
        late.add(30.0, 95.0, succeeded=False, deadline=True)
    assert late.problem(1.0) is None                       # real time: a deadline is the world's
    assert "runs slower than the robot's" in late.problem(50.0)
    assert Pace().problem(50.0, boards_scale=50.0) is None
    assert "time scale 100, the robot at 50: every skill would last 0.5 times" in \
        Pace().problem(50.0, boards_scale=100.0)
