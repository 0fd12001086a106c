"""The wire format is a contract with the boards' firmware (docs/can.md, "The boards'
protocol"). The robot's drivers and the emulated boards share the DBC, so a change to it —
an id, a scale, a byte order — passes every test that runs the two against each other, and
breaks every real board. Here each message's bytes are written by hand from the protocol's
table, never from the DBC: the robot's codec must encode the table's values to exactly these
bytes, and decode these bytes back to exactly those values. And the DBC carries a protocol
version: its content may change only with it.
"""

from __future__ import annotations

import hashlib
import json

import can
import pytest

from maggie_hw.codec import Codec, load_database

# (message, id, who sends it, the bytes (hex), the values) — from docs/can.md's table
FRAMES = [
    ("NMT_Command", 0x000, "PC", "8103", {"Command": "reset_node", "NodeId": 3}),
    ("NMT_Command", 0x000, "PC", "0100", {"Command": "start", "NodeId": 0}),
    ("PC_Heartbeat", 0x701, "PC", "05", {"NodeState": "operational"}),
    ("BASE_Heartbeat", 0x702, "BASE", "00", {"NodeState": "boot_up"}),
    ("BATTERY_Heartbeat", 0x703, "BATTERY", "7F", {"NodeState": "pre_operational"}),
    ("IR_Heartbeat", 0x704, "IR", "04", {"NodeState": "stopped"}),
    # error code 0x5010 (LE: 10 50), register 0x01, manufacturer 0x0102030405 (LE: 05 04 03 02 01)
    ("BASE_Emergency", 0x082, "BASE", "1050010504030201",
     {"ErrorCode": 0x5010, "ErrorRegister": 0x01, "Manufacturer": 0x0102030405}),
    ("BATTERY_Emergency", 0x083, "BATTERY", "0000000000000000",
     {"ErrorCode": 0, "ErrorRegister": 0, "Manufacturer": 0}),
    ("IR_Emergency", 0x084, "IR", "0031810000000000", {"ErrorCode": 0x3100, "ErrorRegister": 0x81,
                                                       "Manufacturer": 0}),
    # go_to (1) place 1 (the lab's player), no duration, seq 7
    ("BASE_Command", 0x202, "PC", "0101000007", {"Command": "go_to", "Target": 1, "Duration": 0.0,
                                                 "Seq": 7}),
    # go_to place 200 = 0xC8 (a world's own places: numbers up to 255), seq 3
    ("BASE_Command", 0x202, "PC", "01C8000003", {"Command": "go_to", "Target": 200, "Duration": 0.0,
                                                 "Seq": 3}),
    # dance (2) for 60.0 s: 600 tenths = 0x0258 (LE: 58 02), seq 255
    ("BASE_Command", 0x202, "PC", "02005802FF", {"Command": "dance", "Target": 0, "Duration": 60.0,
                                                 "Seq": 255}),
    ("BASE_Command", 0x202, "PC", "0002000010", {"Command": "halt", "Target": 2, "Duration": 0.0,
                                                 "Seq": 16}),
    ("BASE_Status", 0x182, "BASE", "02010701", {"NavState": "arrived", "Location": 1, "Seq": 7,
                                                "Ack": "accepted"}),
    ("BASE_Status", 0x182, "BASE", "05020902", {"NavState": "halted", "Location": 2, "Seq": 9,
                                                "Ack": "refused"}),
    ("BASE_Status", 0x182, "BASE", "01000A01", {"NavState": "moving", "Location": 0, "Seq": 10,
                                                "Ack": "accepted"}),
    ("BASE_Status", 0x182, "BASE", "02FF0B01", {"NavState": "arrived", "Location": 255, "Seq": 11,
                                                "Ack": "accepted"}),
    # level 87.65 % = 8765 hundredths = 0x223D (LE: 3D 22); 12.345 V = 0x3039 (39 30); -1.5 A =
    # -1500 mA, two's complement 0xFA24 (24 FA); byte 6 bit 0 the charger (plugged), bit 1 the
    # cut-off (off); byte 7 the counter, 200 = 0xC8
    ("BATTERY_Status", 0x183, "BATTERY", "3D22393024FA01C8",
     {"Level": 87.65, "Voltage": 12.345, "Current": -1.5, "Charger": "plugged", "Cutoff": "off",
      "Counter": 200}),
    # flat: level 0, 10.5 V = 0x2904 (04 29), no current, unplugged, cut off (bit 1: 0x02), counter 0
    ("BATTERY_Status", 0x183, "BATTERY", "0000042900000200",
     {"Level": 0.0, "Voltage": 10.5, "Current": 0.0, "Charger": "unplugged", "Cutoff": "on", "Counter": 0}),
    ("IR_Send", 0x204, "PC", "0113", {"Code": 1, "Seq": 0x13}),
    ("IR_Send", 0x204, "PC", "0214", {"Code": 2, "Seq": 0x14}),
    ("IR_Send", 0x204, "PC", "FF15", {"Code": 255, "Seq": 0x15}),
    ("IR_Ack", 0x184, "IR", "1300", {"Seq": 0x13, "Result": "ok"}),
    ("IR_Ack", 0x184, "IR", "1401", {"Seq": 0x14, "Result": "error"}),
    # 70.0 dB in half decibels: 140 = 0x8C
    ("IR_Sound", 0x284, "IR", "8C", {"Level": 70.0}),
    # the emulated boards at time scale 100, in thousandths: 100000 = 0x000186A0 (A0 86 01 00)
    ("SIM_Clock", 0x780, "SIM", "A0860100", {"TimeScale": 100.0}),
    ("SIM_Clock", 0x780, "SIM", "F4010000", {"TimeScale": 0.5}),
]

# The DBC's protocol version (its VERSION line) and the digest of what it defines at that
# version: a change to any id, length, signal, scale, range, value name or period must come
# with a new version — a firmware author reads the version, not the file.
PROTOCOL = {"maggie-hw 1": "dc396dbe4ddf9412ba37466a83548a529f4a1095a6d7d4827f4f24cb02b5955e",
            # 2: SIM_Clock, the emulated boards' time scale (a real board never sends it)
            "maggie-hw 2": "9a2970839973a0e3e49515e770e9dc83fc2c87efd764836e321c035e7f00719e",
            # 3: places and codes as numbers (1-255), named by each scenario's [wiring]
            "maggie-hw 3": "b19b5febf8afab2de3fcdaf2ba5dd24491e9de2d2416641da5db5a18f62a46c4"}


@pytest.mark.parametrize("name, frame_id, sender, data, values", FRAMES,
                         ids=[f"{f[0]}-{f[3]}" for f in FRAMES])
def test_each_message_is_the_bytes_the_boards_protocol_says(name, frame_id, sender, data, values):
    codec = Codec()
    m = codec.message(name)
    assert (m.frame_id, m.length, list(m.senders)) == (frame_id, len(data) // 2, [sender])
    sent = codec.encode(name, **values)
    assert (sent.arbitration_id, sent.data.hex().upper()) == (frame_id, data)
    got_name, got = codec.decode(can.Message(arbitration_id=frame_id, data=bytes.fromhex(data),
                                             is_extended_id=False))
    assert got_name == name and set(got) == set(values)
    for signal, value in values.items():
        if isinstance(value, str):
            assert got[signal] == value, signal
        else:
            assert got[signal] == pytest.approx(value, abs=1e-9), signal


def test_every_message_of_the_protocol_has_its_literal_frames_and_its_period():
    db = load_database()
    assert {m.name for m in db.messages} == {f[0] for f in FRAMES}
    periods = {m.name: m.cycle_time for m in db.messages if m.cycle_time}
    assert periods == {"PC_Heartbeat": 100, "BASE_Heartbeat": 100, "BATTERY_Heartbeat": 100,
                       "IR_Heartbeat": 100, "BASE_Status": 100, "BATTERY_Status": 100, "IR_Sound": 100,
                       "SIM_Clock": 1000}


def definitions_digest() -> tuple[str, str]:
    """(the DBC's version, a digest of every definition a board's firmware depends on)."""
    db = load_database()
    defs = []
    for m in sorted(db.messages, key=lambda m: m.frame_id):
        defs.append([m.frame_id, m.name, m.length, sorted(m.senders), m.cycle_time,
                     m.dbc.attributes["GenMsgSendType"].value if m.dbc and "GenMsgSendType" in
                     m.dbc.attributes else None,
                     [[s.name, s.start, s.length, s.byte_order, s.is_signed, float(s.scale), float(s.offset),
                       s.minimum, s.maximum, s.unit,
                       sorted((int(k), str(v)) for k, v in (s.choices or {}).items()),
                       sorted(s.receivers)] for s in sorted(m.signals, key=lambda s: s.start)]])
    return str(db.version), hashlib.sha256(json.dumps(defs).encode()).hexdigest()


def test_the_dbc_changes_only_with_its_protocol_version():
    version, digest = definitions_digest()
    assert version in PROTOCOL, f"the DBC's version {version!r} is new: record its digest {digest}"
    assert PROTOCOL[version] == digest, (f"the DBC changed without its VERSION ({version!r}): a board's "
                                         f"firmware would not know; bump it and record {digest}")
