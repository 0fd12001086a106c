"""Where the DBC imitates CANopen it is CANopen: a CANopen stack (the ``canopen`` library)
sees the emulated boards' heartbeats (CiA 301: 0x700 + node id, one byte, the NMT state)
and their emergencies (0x080 + node id) for what they are."""

import can
import canopen
import pytest

from maggie_hw.codec import load_database

from conftest import manual_lab

NODES = {"BASE": 2, "BATTERY": 3, "IR": 4}


class Wire:
    """Hands every frame on the bus to a canopen Network, as its own listener would."""

    def __init__(self, network):
        self.network = network

    def on_message_received(self, msg):
        self.network.notify(msg.arbitration_id, msg.data, msg.timestamp)

    def stop(self):
        pass


def test_the_dbc_uses_cia_301_identifiers():
    db = load_database()
    for board, node in NODES.items():
        hb = db.get_message_by_name(f"{board}_Heartbeat")
        assert (hb.frame_id, hb.length) == (0x700 + node, 1)
        assert db.get_message_by_name(f"{board}_Emergency").frame_id == 0x80 + node
    assert db.get_message_by_name("PC_Heartbeat").frame_id == 0x701


def test_a_canopen_network_sees_the_boards_states_and_faults(lab):
    network = canopen.Network()
    nodes = {b: network.add_node(canopen.RemoteNode(n, canopen.ObjectDictionary())) for b, n in NODES.items()}
    with manual_lab(lab, seed=1) as (env, hw):
        tap = can.Bus(interface="virtual", channel=hw.bus.channel_id)    # a third node on the wire
        sniffer = env.clock.notifier(tap, [Wire(network)])
        env.wait(1.0)
        assert {b: n.nmt.state for b, n in nodes.items()} == {b: "OPERATIONAL" for b in NODES}
        hw.set_faulty("BATTERY")
        env.wait(1.0)
        (error,) = nodes["BATTERY"].emcy.active
        assert error.code == 0x1000 and error.register == 1
        assert env.health["BATTERY"] == "fault"                 # the robot's own drivers agree
        hw.set_faulty("BATTERY", False)
        env.wait(1.0)
        assert nodes["BATTERY"].emcy.active == [] and env.health["BATTERY"] == "ready"
        hw.reboot("IR")
        env.wait(1.0)
        assert nodes["IR"].nmt.state == "OPERATIONAL" and env.health["IR"] == "ready"
        sniffer.stop()
        tap.shutdown()


@pytest.mark.parametrize("board", sorted(NODES))
def test_heartbeats_are_one_byte_on_the_wire(lab, board):
    frames = []
    with manual_lab(lab, seed=1, sniff=frames) as (env, hw):
        env.wait(1.0)
    ids = {0x700 + NODES[board]}
    beats = [m for m in frames if m.arbitration_id in ids]
    assert beats and all(len(m.data) == 1 and m.data[0] == 5 for m in beats)   # 5: operational


def test_the_boards_obey_nmt_commands_from_a_canopen_master(lab):
    """The boards reported NMT states but ignored NMT commands (after STOPPED the heartbeat
    still said OPERATIONAL). A CANopen master — the ``canopen`` library connected to the bus
    itself — stops, starts, sends to pre-operational and resets them, as CiA 301 slaves."""
    from maggie_hw.assembly.virtual import open_virtual_lab
    from maggie_hw.clock import ScaledClock

    with open_virtual_lab(lab, ScaledClock(1.0), seed=1) as virtual:
        network = canopen.Network()
        network.connect(interface="virtual", channel=virtual.channel)
        try:
            base = network.add_node(canopen.RemoteNode(NODES["BASE"], canopen.ObjectDictionary()))
            ir = network.add_node(canopen.RemoteNode(NODES["IR"], canopen.ObjectDictionary()))
            assert base.nmt.wait_for_heartbeat(timeout=10) == "OPERATIONAL"
            status = []
            network.subscribe(0x182, lambda cob, data, t: status.append(t))    # BASE_Status, a PDO
            base.nmt.state = "STOPPED"
            assert wait_for_state(base, "STOPPED")
            status.clear()
            assert wait_for_state(base, "STOPPED")          # a few heartbeats later: still silent
            assert status == []
            assert wait_for_state(ir, "OPERATIONAL")        # the others go on
            base.nmt.state = "PRE-OPERATIONAL"
            assert wait_for_state(base, "PRE-OPERATIONAL")
            base.nmt.state = "OPERATIONAL"
            assert wait_for_state(base, "OPERATIONAL")
            assert wait_for_status(status)                  # its status frames again
            # a reset: a boot-up frame, then operational by itself (without a boot-up frame after
            # the command, this fails: the list stays empty)
            bootups = []
            network.subscribe(0x700 + NODES["IR"], lambda cob, data, t: bootups.extend(data[:1] == b"\0"
                                                                                     and [t] or []))
            ir.nmt.state = "RESET"
            assert wait_for_state(ir, "OPERATIONAL") and bootups
            network.nmt.state = "STOPPED"                   # node 0: every node
            assert all(wait_for_state(n, "STOPPED") for n in (base, ir))
        finally:
            network.disconnect()


def wait_for_state(node, state, beats=40):
    """Whether ``node``'s heartbeat says ``state`` within ``beats`` heartbeats (a ceiling)."""
    return any(node.nmt.wait_for_heartbeat(timeout=10) == state for _ in range(beats))


def wait_for_status(seen, ceiling_s=30.0):
    import time
    end = time.monotonic() + ceiling_s
    while not seen and time.monotonic() < end:
        time.sleep(0.02)
    return bool(seen)
