"""Hardware in the loop across processes: ``maggie hardware-sim --slcan`` plays the boards in
a second process behind an emulated slcan adapter on a pty; the robot opens the pty with
python-can's own slcan interface."""

import json
import signal
import subprocess
import sys
from pathlib import Path

import can
import pytest

from maggie_hw.assembly.session import robot_on_bus
from maggie_hw.clock import ScaledClock
from maggie_hw.loop.experiment import run_protocol
from maggie_hw.runs.registry import policy_factory
from maggie_hw.vocabulary import OUTCOMES, SUCCEEDED

from board_process import slcan_boards


def boards(scale: float, *extra: str):
    with slcan_boards(scale, *extra) as (proc, path):
        yield proc, path


FAITHFUL = 100              # maggie run checks the boards keep its pace: a scale a loaded machine keeps


@pytest.fixture
def faithful_boards():
    yield from boards(FAITHFUL)


@pytest.fixture
def boards_of_another_world():
    """The boards in a lab where going to the player starts the music (the robot is told the lab)."""
    yield from boards(FAITHFUL, "--scenario", str(Path(__file__).parent / "scenarios" /
                                                  "lab_music_on_arrival.toml"))


def test_learning_session_over_slcan_with_the_boards_in_another_process(lab, faithful_boards):
    """Outcomes only: the session runs, its skills mostly succeed, nothing is dropped, and the
    hardware process stops cleanly when told. At a scale a loaded machine keeps (at 1000 on a
    loaded CI machine half the skills missed their deadlines for the machine's sake)."""
    proc, path = faithful_boards
    clock = ScaledClock(FAITHFUL)
    steps = []
    bus = can.Bus(interface="slcan", channel=path, bitrate=1_000_000, sleep_after_open=0)
    try:
        with robot_on_bus(lab, bus, clock) as env:
            result = run_protocol(lab, policy_factory("oql"), 0, env, hours={"explore": 0.3, "exploit": 0.0},
                                  on_step=steps.append)
            drops = env.drivers.drops.snapshot()
    finally:
        bus.shutdown()
    assert result.phases["explore"].decisions > 12
    assert all(s.status in OUTCOMES for s in steps)
    assert sum(s.status == SUCCEEDED for s in steps) > len(steps) / 2
    assert drops == {}
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(timeout=30) == 0                      # it stops cleanly when told


def test_a_frame_log_over_slcan_holds_both_directions_at_robot_time(faithful_boards, tmp_path, capsys):
    """``--can-log`` over a real adapter held only the frames received: no BASE_Command, IR_Send
    or PC heartbeat (an IR_Ack answered a command the log did not have). Over slcan to the
    boards in their process, the log read back by python-can holds both directions, sent ones
    marked, every frame the DBC knows decoded by cantools; and it is at robot time: every
    skill that drives the base has its BASE_Command within its step of the decision log, and
    every IR_Ack comes after an IR_Send."""
    from maggie_hw.cli import main
    from maggie_hw.codec import load_database
    from maggie_hw.service.state.decision_log import DecisionLog

    proc, path = faithful_boards
    frames, steps = tmp_path / "frames.log", tmp_path / "steps.sqlite"
    assert main(["run", "-i", "slcan", "-c", path, "-b", "1000000", "--time-scale", str(FAITHFUL),
                 "--hours", "0.1", "--quiet", "--json", "--can-log", str(frames),
                 "--decision-log", str(steps)]) == 0, capsys.readouterr().err
    db = load_database()
    read = list(can.LogReader(str(frames)))
    names = {m.frame_id: m.name for m in db.messages}
    sent = {names.get(f.arbitration_id) for f in read if not f.is_rx}
    received = {names.get(f.arbitration_id) for f in read if f.is_rx}
    assert {"PC_Heartbeat", "BASE_Command"} <= sent and not sent & {"BATTERY_Status", "IR_Ack"}
    assert {"BATTERY_Status", "BASE_Status", "BASE_Heartbeat", "IR_Ack"} <= received
    for f in read:
        if f.arbitration_id in names:
            db.decode_message(f.arbitration_id, f.data)            # cantools reads each of them
    log = DecisionLog(steps, create=False)
    try:
        rows = list(log.rows())
    finally:
        log.close()
    commands = [f.timestamp for f in read if names.get(f.arbitration_id) == "BASE_Command"]
    driving = [r for r in rows if r["action"] in ("go_to_player", "charge") and r["status"] != "rejected"]
    assert driving
    for r in driving:                                # its command, sent within its own step
        assert any(r["time_s"] - 1e-6 <= t <= r["time_s"] + r["duration_s"] for t in commands), r
    times = [f.timestamp for f in read]
    assert rows[-1]["time_s"] <= times[-1] and times[0] <= rows[0]["time_s"]
    first_send = min((f.timestamp for f in read if names.get(f.arbitration_id) == "IR_Send"), default=None)
    acks = [f.timestamp for f in read if names.get(f.arbitration_id) == "IR_Ack"]
    assert first_send is not None and all(t >= first_send for t in acks)


def test_a_world_that_does_what_the_scenario_forbids_is_said_out_loud(boards_of_another_world, capsys):
    """The robot's perception kept the moves its scenario says cannot happen and nothing showed
    them: a robot whose scenario is wrong learned on, and the operator never heard. Against
    boards in a world where going to the player starts the music, the robot told the lab:
    the move (music not_listening -> listening during go_to_player, which only play makes in
    the lab) is said on stderr the first time, counted in the run's account, and the run
    goes on to its end."""
    from maggie_hw.cli import main

    proc, path = boards_of_another_world
    assert main(["run", "-i", "slcan", "-c", path, "-b", "1000000", "--time-scale", str(FAITHFUL),
                 "--hours", "0.1", "--seed", "2", "--quiet", "--json"]) == 0
    captured = capsys.readouterr()
    out = json.loads(captured.out)
    surprises = {(u["object"], u["from"], u["to"], u["during"]): u["count"] for u in out["unexpected"]}
    arrivals = surprises.get(("music", "not_listening", "listening", "go_to_player"))
    assert arrivals is not None and arrivals >= 1, (surprises, captured.err)
    said = [line for line in captured.err.splitlines() if "says it cannot" in line]
    assert len([x for x in said if "music not_listening -> listening during go_to_player" in x]) == 1
    assert out["results"][0]["phases"]["exploit"]["decisions"] > 0          # it went on


def test_the_boards_in_another_process_over_python_cans_udp_multicast_bus(capsys):
    """docs/can.md showed no way to reach the emulated boards from a second process but slcan:
    python-can's own bus between processes (UDP multicast on the host) carries them too, and
    ``hardware-sim`` says where they are (it said "lab boards on unknown")."""
    from maggie_hw.cli import main
    from maggie_hw.cli.hardware_sim import UDP_GROUP

    proc = subprocess.Popen([sys.executable, "-m", "maggie_hw.cli", "hardware-sim", "-i", "udp_multicast",
                             "-c", UDP_GROUP, "--time-scale", str(FAITHFUL)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == f"udp_multicast {UDP_GROUP}", proc.stderr.read()
        assert main(["run", "-i", "udp_multicast", "-c", UDP_GROUP, "--time-scale", str(FAITHFUL),
                     "--hours", "0.05", "--quiet", "--json"]) == 0
        out = json.loads(capsys.readouterr().out)
        assert out["results"][0]["phases"]["explore"]["decisions"] > 0 and out["dropped_frames"] == {}
    finally:
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=30) == 0
