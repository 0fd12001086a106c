"""The slcan line format of the emulated adapter, checked against python-can's own parser."""


import os
import select

import can
import pytest

from maggie_hw.sim.slcan_pty import SlcanPtyAdapter, decode_frame, encode_frame

from service_helpers import wait_until


@pytest.mark.parametrize("msg, line", [
    (can.Message(arbitration_id=0x182, data=b"\x01\x02\x03\x04", is_extended_id=False),
     b"t18240102030\x34\r"),
    (can.Message(arbitration_id=0x701, data=b"\x05\x00", is_extended_id=False), b"t70120500\r"),
    (can.Message(arbitration_id=0x1ABCDEF0, data=b"\xff", is_extended_id=True), b"T1ABCDEF01FF\r"),
])
def test_encode_and_decode(msg, line):
    assert encode_frame(msg) == line
    back = decode_frame(line[:-1].decode())
    assert back.arbitration_id == msg.arbitration_id and bytes(back.data) == bytes(msg.data)
    assert back.is_extended_id == msg.is_extended_id


def test_malformed_lines():
    assert decode_frame("t18") is None
    assert decode_frame("t1829" + "00" * 9) is None
    assert decode_frame("t182400") is None


def test_python_can_slcan_talks_to_the_adapter():
    """python-can's slcan interface opens the pty; frames cross both ways."""
    far = can.Bus(interface="virtual", channel="slcan-codec-test")
    near = can.Bus(interface="virtual", channel="slcan-codec-test")
    adapter = SlcanPtyAdapter(near)
    notifier = can.Notifier(near, [adapter])
    adapter.start_bridge()
    robot = can.Bus(interface="slcan", channel=adapter.path, sleep_after_open=0, bitrate=1_000_000)
    try:
        robot.send(can.Message(arbitration_id=0x202, data=b"\x01\x01\x00\x00\x09", is_extended_id=False))
        got = far.recv(timeout=2.0)
        assert got is not None and got.arbitration_id == 0x202 and bytes(got.data) == b"\x01\x01\x00\x00\x09"
        far.send(can.Message(arbitration_id=0x284, data=b"\x88", is_extended_id=False))
        back = None
        for _ in range(20):
            back = robot.recv(timeout=0.2)
            if back is not None:
                break
        assert back is not None and back.arbitration_id == 0x284 and bytes(back.data) == b"\x88"
        # counted once written (after the far end may already have the frame): wait for it,
        # with a ceiling for a stuck adapter, never a window the test depends on
        assert wait_until(lambda: adapter.frames_in == 1 and adapter.frames_out == 1, timeout=30.0)
    finally:
        robot.shutdown()
        notifier.stop()
        adapter.stop_bridge()
        near.shutdown()
        far.shutdown()


def test_line_noise_asked_for_before_the_channel_is_open_reaches_the_robot_after_it_opens():
    """Bytes put on the pty before the robot opens its port are flushed by the open and never
    seen: the adapter holds them until the robot has opened the channel."""
    with can.Bus(interface="virtual", channel="noise-test") as bus:
        adapter = SlcanPtyAdapter(bus)
        adapter.start_bridge()
        fd = os.open(adapter.path, os.O_RDWR | os.O_NOCTTY)
        try:
            adapter.line_noise()
            ready, _, _ = select.select([fd], [], [], 0)
            assert not ready                      # nothing yet: the channel is closed
            os.write(fd, b"O\r")
            got = b""
            while len(got) < 2:
                ready, _, _ = select.select([fd], [], [], 30)
                assert ready, f"no reply to O, got {got!r}"
                got += os.read(fd, 4096)
            assert got == b"\r\xff"                 # the OK, then the noise
            adapter.line_noise(b"\xfe")             # open now: sent at once
            ready, _, _ = select.select([fd], [], [], 30)
            assert ready and os.read(fd, 4096) == b"\xfe"
        finally:
            os.close(fd)
            adapter.stop_bridge()
