"""Drivers on their own: decoding into events, counting drops, heartbeat supervision.

Frames are handed to the listeners directly and time is stepped by a manual clock, so
every period boundary is exact."""

import can
import pytest

from maggie_hw.clock import ManualClock
from maggie_hw.codec import Codec
from maggie_hw.drivers.events import (
    ABSENT,
    FAULT,
    LOST,
    NOT_READY,
    READY,
    RESET,
    BaseStatus,
    BatteryStatus,
    BoardHealth,
    IrAck,
    SoundLevel,
)
from maggie_hw.robot.board_drivers import RobotDrivers

codec = Codec()


class Recorder(can.BusABC):
    """A bus that keeps what is sent to it (stands in for the wire)."""

    def __init__(self):
        super().__init__(channel="rec")
        self.sent = []

    def send(self, msg, timeout=None):
        self.sent.append(msg)

    def _recv_internal(self, timeout):
        return None, False


@pytest.fixture
def rig():
    clock = ManualClock()
    bus = Recorder()
    drivers = RobotDrivers(bus, clock, codec)
    yield clock, bus, drivers
    drivers.pc.stop_beating()


def feed(drivers, name, **signals):
    msg = codec.encode(name, **signals)
    for listener in drivers.listeners:
        listener.on_message_received(msg)


def drain(drivers):
    out = []
    while not drivers.events.empty():
        out.append(drivers.events.get_nowait())
    return out


def hb(drivers, board, state="operational"):
    feed(drivers, f"{board}_Heartbeat", NodeState=state)


def emcy(drivers, board, code, register=0):
    feed(drivers, f"{board}_Emergency", ErrorCode=code, ErrorRegister=register, Manufacturer=0)


def test_status_frames_become_events_only_on_change(rig):
    clock, bus, d = rig
    feed(d, "BASE_Status", NavState="moving", Location=0, Seq=1, Ack="accepted")
    feed(d, "BASE_Status", NavState="moving", Location=0, Seq=1, Ack="accepted")
    feed(d, "BATTERY_Status", Level=80.0, Voltage=26.0, Current=-1.5, Charger="unplugged",
         Cutoff="off", Counter=1)
    feed(d, "IR_Sound", Level=68.0)
    feed(d, "IR_Sound", Level=68.0)
    feed(d, "IR_Ack", Seq=4, Result="ok")
    ev = drain(d)
    assert [type(e) for e in ev] == [BaseStatus, BatteryStatus, SoundLevel, IrAck]
    assert ev[0].nav == "moving" and ev[1].level == 80.0 and not ev[1].plugged
    assert ev[2].db == 68.0 and ev[3].ok


def test_commands_are_encoded_with_the_dbc(rig):
    clock, bus, d = rig
    seq = d.base.go_to(1)
    seq2 = d.ir.send_code(2)
    name, values = codec.decode(bus.sent[0])
    assert name == "BASE_Command" and values["Command"] == "go_to" and values["Target"] == 1
    assert values["Seq"] == seq
    assert codec.decode(bus.sent[1]) == ("IR_Send", {"Code": 2, "Seq": seq2})


def test_bad_frames_are_counted_and_dropped(rig):
    clock, bus, d = rig
    frames = [can.Message(arbitration_id=0x55, data=b"\x01", is_extended_id=False),
              can.Message(arbitration_id=387, data=b"\x00", is_extended_id=False),
              can.Message(arbitration_id=387, data=b"\xff\xff" + bytes(6), is_extended_id=False),
              can.Message(arbitration_id=386, data=bytes([77, 0, 0, 0]), is_extended_id=False)]
    for msg in frames:
        for listener in d.listeners:
            listener.on_message_received(msg)
    assert drain(d) == []
    assert d.drops.snapshot() == {"unknown_id": 1, "wrong_length": 1, "out_of_range": 2}


def test_heartbeat_supervision(rig):
    clock, bus, d = rig
    base = d.base
    assert base.health == ABSENT
    clock.advance(10.0)                    # nothing seen yet: absent is not lost
    base.poll()
    assert base.health == ABSENT and drain(d) == []
    hb(d, "BASE", "boot_up")               # first boot-up: not a reset
    hb(d, "BASE")
    assert base.health == READY
    assert [(e.board, e.state) for e in drain(d)] == [("BASE", READY)]
    clock.advance(0.29)                    # under 3 periods (0.3 s): not yet lost
    base.poll()
    assert base.health == READY
    clock.advance(0.02)
    base.poll()
    ev = drain(d)
    assert base.health == LOST and [e.state for e in ev] == [LOST]
    hb(d, "BASE", "boot_up")               # it comes back by rebooting: a reset, reported
    assert base.health == RESET
    hb(d, "BASE")
    assert base.health == READY
    assert [e.state for e in drain(d)] == [RESET, READY]
    emcy(d, "BASE", 0x1000, register=1)            # a CiA 301 emergency: a fault
    assert base.health == FAULT
    hb(d, "BASE")                                  # operational heartbeats do not clear it
    assert base.health == FAULT
    emcy(d, "BASE", 0)                             # the error reset does
    assert base.health == READY
    ev = drain(d)
    assert [(e.state, e.detail) for e in ev] == [(FAULT, "emergency 0x1000, error register 0x01"),
                                                 (READY, "the fault is over")]
    assert all(isinstance(e, BoardHealth) for e in ev)


def test_a_board_told_to_stop_is_not_ready_not_at_fault(rig):
    """An NMT-stopped board showed as ``BASE fault``; it was told to stop, and its driver
    knows it: not ready, with its node state, and ready again when started."""
    clock, bus, d = rig
    base = d.boards["BASE"]
    hb(d, "BASE")
    hb(d, "BASE", "stopped")
    assert base.health == NOT_READY and not base.ready
    hb(d, "BASE", "pre_operational")
    assert base.health == NOT_READY
    hb(d, "BASE")
    assert base.health == READY
    assert [(e.state, e.detail) for e in drain(d)] == [
        (READY, ""), (NOT_READY, "node state stopped"), (READY, "")]


def test_pc_heartbeat_is_periodic_in_bus_time():
    """Boot-up, then an operational heartbeat at once and every period (100 ms of bus time);
    on a manual clock the frames are sent exactly as time passes."""
    clock = ManualClock(scale=10.0)                # 1 s of bus time = 10 robot-s
    bus = Recorder()
    drivers = RobotDrivers(bus, clock, codec)
    drivers.pc.start_beating()
    clock.advance(10.0 * 0.35)                     # 0.35 s of bus time
    drivers.pc.stop_beating()
    clock.advance(10.0)
    frames = [codec.decode(m) for m in bus.sent]
    assert frames[0] == ("PC_Heartbeat", {"NodeState": "boot_up"})
    assert frames[1:] == [("PC_Heartbeat", {"NodeState": "operational"})] * 4
    assert all(len(m.data) == 1 for m in bus.sent)          # CiA 301: one byte, the NMT state
    bus.shutdown()


def test_pc_heartbeat_uses_python_cans_send_periodic_on_a_real_clock():
    from maggie_hw.clock import RealClock

    class Periodic(Recorder):
        def send_periodic(self, msg, period, duration=None, store_task=True, **kwargs):
            self.periodic = (codec.decode(msg), period, store_task)
            return type("Task", (), {"stop": lambda self: None})()

    bus = Periodic()
    drivers = RobotDrivers(bus, RealClock(), codec)
    drivers.pc.start_beating()
    assert bus.periodic == (("PC_Heartbeat", {"NodeState": "operational"}), 0.1, False)
    drivers.pc.stop_beating()
    bus.shutdown()
