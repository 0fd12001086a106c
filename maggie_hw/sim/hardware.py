"""The lab's boards, emulated on a CAN bus around the very same ``World`` as the fast simulator.

``LabHardware`` plays the base, the battery acquisition board and the IR board: it answers
the robot PC's commands by starting the world's actions (go-to player = ``go_to_player``,
go-to dock = ``charge``, dance = ``dance``, IR play/stop = ``play``/``stop``), advances the
world with the clock, and reports what the world is in as status frames, exactly as the
real boards would. Same bytes as the robot, same DBC.

The base stops its motors when the PC's heartbeat is missing for 0.5 s (bus time) and
refuses to move without one. Faults can be injected while it runs: silence a board,
refuse commands, fail the next navigation, stall charging, send garbage frames.
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass, field
from typing import Any

import can
import numpy as np

from maggie_hw.clock import Clock
from maggie_hw.errors import InfeasibleActionError
from maggie_hw.protocol import Codec, FrameRejected
from maggie_hw.scenario.model import Scenario
from maggie_hw.sim.world import World

WATCHDOG_S = 0.5
STATUS_PERIOD_S = 0.1
TICK_S = 0.001                    # wall time between physics steps
MUSIC_DB, QUIET_DB = 68.0, 38.0
BOARDS = ("BASE", "BATTERY", "IR")

# Which world action each board command starts (the lab's wiring).
GO_TO_ACTION = {"player": "go_to_player", "dock": "charge"}
DANCE_ACTION = "dance"
IR_ACTION = {"play": "play", "stop": "stop"}


@dataclass
class Faults:
    """Injected faults; set fields while the hardware runs."""

    silent: set[str] = field(default_factory=set)         # boards that send nothing at all
    refuse: set[str] = field(default_factory=set)         # boards that refuse every command
    fail_next_navigation: bool = False
    stall_charging: bool = False
    faulty: set[str] = field(default_factory=set)         # boards whose heartbeat reports a fault


class LabHardware:
    """The three boards of the lab on ``bus``, around ``world``. Attach to a Notifier, then
    ``start_hardware()``; ``stop_hardware()`` ends the physics thread and the heartbeats."""

    def __init__(self, bus: can.BusABC, codec: Codec, clock: Clock, world: World,
                 rng: np.random.Generator | None = None) -> None:
        self.bus = bus
        self.codec = codec
        self.clock = clock
        self.world = world
        self.scenario: Scenario = world.scenario
        self.faults = Faults()
        self.rng = rng or np.random.default_rng()
        s = self.scenario
        self._player = s.object_index("player")
        self._music = s.object_index("music")
        self._dock = s.object_index("dock")
        self._near = {s.state_index("player", "near_off"), s.state_index("player", "near_on")}
        self._listening = s.state_index("music", "listening")
        self._plugged = s.state_index("dock", "plugged")
        self._battery = 0
        self._base_actions = {s.action_index(a) for a in (*GO_TO_ACTION.values(), DANCE_ACTION)}
        self.lock = threading.RLock()
        self.nav = "idle"
        self.base_seq, self.base_ack = 0, "none"
        self.last_pc_heartbeat: float | None = None
        self.watchdog_trips = 0
        self._sent: dict[str, tuple[Any, float]] = {}
        self._heartbeats: dict[str, Any] = {}
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._navigation_fails_at: float | None = None
        self._listener = _CommandListener(self)

    # -- lifecycle ----------------------------------------------------------------------
    @property
    def listener(self) -> can.Listener:
        return self._listener

    def start_hardware(self) -> None:
        for board in BOARDS:
            self._start_heartbeat(board, boot=True)
        self._stop.clear()
        self._thread = threading.Thread(target=self._physics, name="lab-hardware", daemon=True)
        self._thread.start()

    def stop_hardware(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5)
            self._thread = None
        for board in list(self._heartbeats):
            self._stop_heartbeat(board)

    def _start_heartbeat(self, board: str, boot: bool = False) -> None:
        name = f"{board}_Heartbeat"
        if boot:
            self._send(self.codec.encode(name, NodeState="boot_up", Fault="ok"))
        msg = self._heartbeat_msg(board)
        self._heartbeats[board] = self.bus.send_periodic(msg, self.codec.cycle_s(name), store_task=False)

    def _heartbeat_msg(self, board: str) -> can.Message:
        fault = "fault" if board in self.faults.faulty else "ok"
        return self.codec.encode(f"{board}_Heartbeat", NodeState="operational", Fault=fault)

    def _stop_heartbeat(self, board: str) -> None:
        task = self._heartbeats.pop(board, None)
        if task is not None:
            task.stop()

    # -- fault injection ----------------------------------------------------------------
    def silence(self, board: str, silent: bool = True) -> None:
        """Stop (or resume) everything ``board`` sends, heartbeat included."""
        with self.lock:
            if silent:
                self.faults.silent.add(board)
                self._stop_heartbeat(board)
            else:
                self.faults.silent.discard(board)
                if board not in self._heartbeats:
                    self._start_heartbeat(board)

    def reboot(self, board: str) -> None:
        """The board restarts: a boot-up heartbeat, then operational again."""
        with self.lock:
            self._stop_heartbeat(board)
            self._start_heartbeat(board, boot=True)

    def set_faulty(self, board: str, faulty: bool = True) -> None:
        with self.lock:
            (self.faults.faulty.add if faulty else self.faults.faulty.discard)(board)
            task = self._heartbeats.get(board)
            if task is not None:
                task.modify_data(self._heartbeat_msg(board))

    def stall_charging(self, stalled: bool = True) -> None:
        with self.lock:
            self.faults.stall_charging = stalled
            if stalled:
                self.world.level_rate_fault[self._battery] = 0.0
            else:
                self.world.level_rate_fault.pop(self._battery, None)

    def send_garbage(self, n: int) -> None:
        """``n`` frames the robot must count and drop: unknown ids, wrong lengths, bad values."""
        for i in range(n):
            kind = i % 4
            if kind == 0:
                msg = can.Message(arbitration_id=int(self.rng.integers(0x000, 0x100)),
                                  data=bytes(self.rng.integers(0, 256, 8, dtype=np.uint8)),
                                  is_extended_id=False)
            elif kind == 1:
                msg = can.Message(arbitration_id=self.codec.frame_id("BATTERY_Status"),
                                  data=bytes(3), is_extended_id=False)
            elif kind == 2:       # level 655.35 %
                msg = can.Message(arbitration_id=self.codec.frame_id("BATTERY_Status"),
                                  data=b"\xff\xff" + bytes(5), is_extended_id=False)
            else:                 # an undefined navigation state
                msg = can.Message(arbitration_id=self.codec.frame_id("BASE_Status"),
                                  data=bytes([200, 0, 0, 0]), is_extended_id=False)
            self._send(msg)

    # -- commands (Notifier thread) -----------------------------------------------------
    def on_command(self, name: str, values: dict[str, Any]) -> None:
        with self.lock:
            if name == "PC_Heartbeat":
                if values["NodeState"] == "operational":
                    self.last_pc_heartbeat = self.clock.bus_now()
            elif name == "BASE_Command" and "BASE" not in self.faults.silent:
                self._base_command(values)
            elif name == "IR_Send" and "IR" not in self.faults.silent:
                self._ir_command(values)

    def _pc_alive(self) -> bool:
        return (self.last_pc_heartbeat is not None
                and self.clock.bus_now() - self.last_pc_heartbeat <= WATCHDOG_S)

    def _base_command(self, values: dict[str, Any]) -> None:
        self.base_seq = values["Seq"]
        command = values["Command"]
        if command == "halt":
            self._halt("halted by command")
            self.base_ack = "accepted"
        elif "BASE" in self.faults.refuse or not self._pc_alive():
            self.base_ack = "refused"
        else:
            action = GO_TO_ACTION.get(values["Target"]) if command == "go_to" else DANCE_ACTION
            if action is None or not self._begin(action):
                self.base_ack = "refused"
            else:
                self.base_ack = "accepted"
                self.nav = "dancing" if command == "dance" else "moving"
                if command == "go_to" and self.faults.fail_next_navigation:
                    self.faults.fail_next_navigation = False
                    spec = self.world.activity.action
                    self._navigation_fails_at = self.clock.now() + spec.duration_s / 2
        self._publish_base(force=True)

    def _ir_command(self, values: dict[str, Any]) -> None:
        ok = "IR" not in self.faults.refuse
        self._send(self.codec.encode("IR_Ack", Seq=values["Seq"], Result="ok" if ok else "error"))
        if ok:
            # The code is emitted; whether the player reacts is the world's business.
            self._begin(IR_ACTION[values["Code"]])

    def _begin(self, action: str) -> bool:
        self.world.advance(self.clock.now())
        self._collect()
        act = self.world.activity
        if act is not None and act.stage == "until":
            # parked at the dock waiting for a full battery: a new command moves on
            self.world.cancel("superseded by a new command")
            self.world.take_finished()
        try:
            self.world.begin(self.scenario.action_index(action))
            return True
        except InfeasibleActionError:
            return False

    def _halt(self, reason: str) -> None:
        act = self.world.activity
        if act is not None and act.action is not None and act.action.index in self._base_actions \
                and act.stage == "timed":
            self.world.cancel(reason)
            self.world.take_finished()
            self.nav = "halted"
        self._navigation_fails_at = None

    # -- physics (own thread) -----------------------------------------------------------
    def _physics(self) -> None:
        while not self._stop.is_set():
            with self.lock:
                self.step()
                wait = TICK_S
                act = self.world.activity
                if act is not None and act.stage in ("timed", "inactive"):
                    # wake right at the end of the timed part, not up to a tick later
                    ahead = self.clock.to_bus(act.stage_end_s - self.clock.now())
                    wait = min(TICK_S, max(ahead, 0.0))
            self._stop.wait(wait)

    def step(self) -> None:
        """Advance the world to the clock's time and publish what changed."""
        now = self.clock.now()
        if self._navigation_fails_at is not None and now >= self._navigation_fails_at:
            self.world.advance(self._navigation_fails_at)
            self._navigation_fails_at = None
            if self.world.activity is not None and self.world.activity.stage == "timed":
                self.world.cancel("navigation failed")
                self.world.take_finished()
                self.nav = "failed"
        self.world.advance(now)
        self._collect()
        if self.nav in ("moving", "dancing") and not self._pc_alive():
            self.watchdog_trips += 1
            self._halt("PC heartbeat missing")
        self._publish_base()
        self._publish_battery()
        self._publish_sound()

    def _collect(self) -> None:
        """Turn the world's activity progress into navigation states."""
        act = self.world.activity
        if act is None:
            return
        if act.stage == "inactive" and self.nav != "failed":
            self.nav = "failed"                  # depleted: carried to the dock
            self._navigation_fails_at = None
        elif act.stage == "until" and self.nav == "moving":
            self.nav = "arrived"                 # at the dock, charging
        if act.stage == "done":
            if act.action is not None and act.action.index in self._base_actions \
                    and self.nav in ("moving", "dancing"):
                self.nav = "arrived" if self.nav == "moving" else "idle"
            self.world.take_finished()

    def location(self) -> str:
        s = self.world.states
        if s[self._player] in self._near:
            return "near_player"
        return "at_dock" if s[self._dock] == self._plugged else "elsewhere"

    def _publish(self, board: str, name: str, content: Any, force: bool, **signals: Any) -> None:
        if board in self.faults.silent:
            return
        now = self.clock.bus_now()
        last = self._sent.get(name)
        if force or last is None or last[0] != content or now - last[1] >= STATUS_PERIOD_S:
            self._sent[name] = (content, now)
            self._send(self.codec.encode(name, **signals))

    def _publish_base(self, force: bool = False) -> None:
        loc = self.location()
        self._publish("BASE", "BASE_Status", (self.nav, loc, self.base_seq, self.base_ack), force,
                      NavState=self.nav, Location=loc, Seq=self.base_seq, Ack=self.base_ack)

    def _publish_battery(self) -> None:
        level = math.floor(self.world.levels[self._battery] * 100.0 + 1e-6) / 100.0
        plugged = self.world.states[self._dock] == self._plugged
        rate = self.world.level_rates()[self._battery] * 60.0          # %/min
        current = max(min(rate, 30.0), -30.0)
        self._publish("BATTERY", "BATTERY_Status", (level, plugged), False, Level=level,
                      Voltage=22.0 + 0.05 * level, Current=current,
                      Charger="plugged" if plugged else "unplugged")

    def _publish_sound(self) -> None:
        db = MUSIC_DB if self.world.states[self._music] == self._listening else QUIET_DB
        self._publish("IR", "IR_Sound", db, False, Level=db)

    def _send(self, msg: can.Message) -> None:
        try:
            self.bus.send(msg)
        except can.CanError:
            pass                                  # a real board would retry; the robot notices


class _CommandListener(can.Listener):
    """Decodes what the PC sends; anything else on the bus is not the boards' business."""

    def __init__(self, hw: LabHardware) -> None:
        self.hw = hw
        self.ids = {hw.codec.frame_id(n): n for n in ("PC_Heartbeat", "BASE_Command", "IR_Send")}

    def on_message_received(self, msg: can.Message) -> None:
        name = self.ids.get(msg.arbitration_id)
        if name is None:
            return
        try:
            _, values = self.hw.codec.decode(msg)
        except FrameRejected:
            return
        self.hw.on_command(name, values)

    def on_error(self, exc: Exception) -> None:
        pass
