"""The emulated boards as CiA 301 nodes: their heartbeats and the NMT state each is in.

A board boots with a boot-up heartbeat and starts itself (CiA 301's auto-start), then beats
its NMT state every cycle. An NMT command for a node (0: all) puts it in another state or
resets it; a board not operational sends no status frames and takes no commands. Which
board does what on leaving operational (the base halts) is the boards' (``sim.hardware``).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator

import can

from maggie_hw.clock import Clock, PeriodicTask
from maggie_hw.codec import Codec

BOARDS = ("BASE", "BATTERY", "IR")
OPERATIONAL = "operational"
RESET = "reset"
# an NMT command -> the state it puts a board in
NMT_STATES = {"start": OPERATIONAL, "stop": "stopped", "pre_operational": "pre_operational"}
RESETS = ("reset_node", "reset_communication")


class BoardNodes:
    """The heartbeats of ``BOARDS`` on ``bus`` and their NMT states; ``send`` puts one frame
    on the bus as the boards send theirs (their lock held)."""

    def __init__(self, bus: can.BusABC, codec: Codec, clock: Clock,
                 send: Callable[[can.Message], None]) -> None:
        self.bus, self.codec, self.clock, self.send = bus, codec, clock, send
        # CiA 301: node id = heartbeat id - 0x700
        self.node_ids = {b: codec.frame_id(f"{b}_Heartbeat") - 0x700 for b in BOARDS}
        self.state = dict.fromkeys(BOARDS, OPERATIONAL)
        self._heartbeats: dict[str, PeriodicTask] = {}

    def operational(self, board: str) -> bool:
        return self.state[board] == OPERATIONAL

    def beating(self, board: str) -> bool:
        return board in self._heartbeats

    def start(self, board: str, boot: bool = False) -> None:
        """Its heartbeat, every cycle; after a boot-up heartbeat, operational, if ``boot``."""
        name = f"{board}_Heartbeat"
        if boot:
            self.send(self.codec.encode(name, NodeState="boot_up"))
            self.state[board] = OPERATIONAL
        msg = self.codec.encode(name, NodeState=self.state[board])
        self._heartbeats[board] = self.clock.send_periodic(self.bus, msg, self.codec.cycle_s(name))

    def stop(self, board: str) -> None:
        task = self._heartbeats.pop(board, None)
        if task is not None:
            task.stop()

    def stop_all(self) -> None:
        for board in list(self._heartbeats):
            self.stop(board)

    def commanded(self, command: str, node: int, silent: set[str]) -> Iterator[tuple[str, str]]:
        """The boards an NMT ``command`` for ``node`` changes, and to what: RESET, or the
        state it puts them in (a silenced board hears nothing; one already there is not
        changed). The caller acts on each, then :meth:`enter` sets its state."""
        for board in BOARDS:
            if node not in (0, self.node_ids[board]) or board in silent:
                continue
            if command in RESETS:
                yield board, RESET
                continue
            state = NMT_STATES.get(command)
            if state is not None and state != self.state[board]:
                yield board, state

    def enter(self, board: str, state: str) -> None:
        """``board`` in NMT ``state``, its heartbeat saying so from now on."""
        self.state[board] = state
        self.stop(board)
        self.start(board)
