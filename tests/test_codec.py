"""The shipped DBC: complete, strict, documented; decoding checks length, enums and ranges."""

import subprocess
import sys

import can
import cantools
import pytest

from maggie_hw.codec import OUT_OF_RANGE, UNKNOWN_ID, WRONG_LENGTH, Codec, FrameRejected, load_database


def test_dbc_has_every_node_and_message():
    db = load_database()
    assert sorted(n.name for n in db.nodes) == ["BASE", "BATTERY", "IR", "PC", "SIM"]
    names = {m.name for m in db.messages}
    assert names == {"NMT_Command", "PC_Heartbeat", "BASE_Heartbeat", "BATTERY_Heartbeat", "IR_Heartbeat",
                     "BASE_Emergency", "BATTERY_Emergency", "IR_Emergency",
                     "BASE_Command", "BASE_Status", "BATTERY_Status", "IR_Send", "IR_Ack", "IR_Sound",
                     "SIM_Clock"}
    for m in db.messages:
        assert m.comment, f"{m.name} has no comment"
        assert m.senders, f"{m.name} has no sender"
    for name in ("PC_Heartbeat", "BASE_Heartbeat", "BATTERY_Heartbeat", "IR_Heartbeat",
                 "BASE_Status", "BATTERY_Status", "IR_Sound"):
        assert db.get_message_by_name(name).cycle_time == 100
    for m in db.messages:                       # every frame says when it is sent
        assert m.send_type in ("Cyclic", "CyclicAndChange", "Event"), m.name
    nav = db.get_message_by_name("BASE_Status").get_signal_by_name("NavState")
    assert {str(v) for v in nav.choices.values()} == {"idle", "moving", "arrived", "failed",
                                                      "dancing", "halted"}


def test_cantools_dump_shows_it_cleanly():
    from importlib import resources
    path = resources.files("maggie_hw") / "maggie.dbc"
    out = subprocess.run([sys.executable, "-m", "cantools", "dump", str(path)],
                         capture_output=True, text=True, check=True)
    assert "BASE_Status" in out.stdout and "Cycle time:     100 ms" in out.stdout
    assert out.stderr == ""


def test_round_trip_every_message():
    c = Codec()
    samples = {
        "PC_Heartbeat": dict(NodeState="operational"),
        "BASE_Emergency": dict(ErrorCode=0x1000, ErrorRegister=1, Manufacturer=0),
        "BASE_Command": dict(Command="dance", Target=0, Duration=60.0, Seq=7),
        "BASE_Status": dict(NavState="arrived", Location=1, Seq=7, Ack="accepted"),
        "BATTERY_Status": dict(Level=87.25, Voltage=26.3, Current=-1.5, Charger="unplugged",
                               Cutoff="off", Counter=255),
        "IR_Send": dict(Code=1, Seq=3),
        "IR_Ack": dict(Seq=3, Result="error"),
        "IR_Sound": dict(Level=68.0),
    }
    for name, signals in samples.items():
        decoded_name, values = c.decode(c.encode(name, **signals))
        assert decoded_name == name
        if name == "BATTERY_Status":
            assert {k: values[k] for k in ("Charger", "Cutoff")} == {"Charger": "unplugged", "Cutoff": "off"}
            assert [values[k] for k in ("Level", "Voltage", "Current", "Counter")] == \
                pytest.approx([signals[k] for k in ("Level", "Voltage", "Current", "Counter")])
        else:
            assert values == signals


def test_encoding_is_strict():
    with pytest.raises(cantools.database.EncodeError):
        Codec().encode("BATTERY_Status", Level=120.0, Voltage=1.0, Current=0.0, Charger="plugged",
                       Cutoff="off", Counter=0)


@pytest.mark.parametrize("arb, data, reason", [
    (0x123, b"\x00", UNKNOWN_ID),
    (387, b"\x00\x00\x00", WRONG_LENGTH),
    (387, bytes(7), WRONG_LENGTH),
    (387, b"\xff\xff" + bytes(6), OUT_OF_RANGE),          # 655.35 %
    (386, bytes([200, 0, 0, 0]), OUT_OF_RANGE),           # undefined navigation state
    (516, bytes([0, 1]), OUT_OF_RANGE),                   # IR code 0 is not defined
])
def test_rejected_frames_say_why(arb, data, reason):
    with pytest.raises(FrameRejected) as err:
        Codec().decode(can.Message(arbitration_id=arb, data=data, is_extended_id=False))
    assert err.value.reason == reason
