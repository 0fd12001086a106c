"""The robot's boards, emulated on a CAN bus around the very same ``World`` as the fast simulator.

``EmulatedBoards`` plays the base, the battery acquisition board and the IR board: it answers
the robot PC's commands by starting the world's actions (which action a go-to place, the
dance or an IR code starts comes from the scenario's wiring, the same record the robot's
skills are built from), advances the world with the clock, and reports what the world is in
as status frames — the place, the sound, the charger's contact its states show
(``Wiring.readings``) — exactly as real boards in such a room would. Same bytes as the robot,
same DBC.

Status frames go out every 100 ms of bus time and at once on a change (the battery's on
every change of its 0.01 % reading, or, where the world gives the battery a gauge, on every
sample the gauge takes — the world's own readings, so both paths read alike; its counter
tells a new sample from a repetition). The battery's cut-off is on while the robot, run
flat, sits out its time at the dock.

What the world makes vary the boards render as they would (``sim.board_io``). The physics
runs as a ticker of the clock: on a real or scaled clock a thread waking at least every
millisecond, on a manual clock an event at the exact moment of the next change (the world's
next breakpoint, the next reading, the next periodic frame, the watchdog's deadline), so a
manual-clock run is exact.

The base stops its motors when the PC's heartbeat is missing for 0.5 s (bus time) and
refuses to move without one. Faults can be injected while it runs (``board_io.Faults``).
"""

from __future__ import annotations

import contextlib
import threading
from typing import Any

import can
import numpy as np

from maggie_hw.clock import Clock, PeriodicTask, Ticker
from maggie_hw.codec import Codec
from maggie_hw.errors import InfeasibleActionError
from maggie_hw.scenario.model import Scenario
from maggie_hw.sim import board_io
from maggie_hw.sim.activity import FAILED_BY_ITSELF, Activity
from maggie_hw.sim.board_nodes import BOARDS, OPERATIONAL, RESET, BoardNodes
from maggie_hw.sim.world import World
from maggie_hw.vocabulary import FAILED, PhaseMetrics
from maggie_hw.wiring import Readings, Wiring

WATCHDOG_S = 0.5
STATUS_PERIOD_S = 0.1
TICK_S = 0.001                    # longest wall time between physics steps (real, scaled clocks)
MIN_TICK_S = 1e-9                 # robot time: the shortest step to a next change
HEARD_OVER_DB, QUIET_UNDER_DB = 18.0, 12.0     # the room's sound around the wiring's threshold
GENERIC_ERROR = 0x1000            # CiA 301 emergency error code


class EmulatedBoards:
    """The three boards on ``bus``, around ``world`` (wired by its scenario's ``[wiring]``).
    Attach ``listener`` to the bus's notifier, then ``start_hardware()``; ``stop_hardware()``
    ends the physics ticker and the heartbeats."""

    def __init__(self, bus: can.BusABC, codec: Codec, clock: Clock, world: World,
                 rng: np.random.Generator | None = None) -> None:
        self.bus = bus
        self.codec = codec
        self.clock = clock
        self.world = world
        self.scenario: Scenario = world.scenario
        self.wiring = w = Wiring(world.scenario)
        board_io.check_renderable(w, world.scenario)
        self.faults = board_io.Faults()
        self.rng = rng or np.random.default_rng()
        self._battery = w.battery
        self._charges = w.charges()
        self._charged_at: int | None = None        # the place of the last charge it was sent to
        threshold = w.sound_threshold_db
        self._heard_db = min(threshold + HEARD_OVER_DB, 120.0)
        self._quiet_db = max(threshold - QUIET_UNDER_DB, 0.0)
        self._go_to = w.base_targets()
        self._dance = w.dance_action()
        self._ir = w.ir_codes()
        self._base_actions = set(self._go_to.values()) | ({self._dance} if self._dance is not None else set())
        self.lock = threading.RLock()
        self.nav = "idle"
        self.base_seq, self.base_ack = 0, "none"
        self.last_pc_heartbeat: float | None = None
        self.watchdog_trips = 0
        self._sent: dict[str, tuple[Any, float]] = {}
        self._sim_clock: PeriodicTask | None = None
        self._ticker: Ticker | None = None
        self._navigation_fails_at: float | None = None
        self._gauged = self._battery is not None and self._battery in world.gauges
        self._read_level: float | None = None       # the last floored reading (no gauge)
        self._samples = 0                            # ... and how many it has changed
        self._listener = board_io.CommandListener(self.codec, self.on_command)
        self.nodes = BoardNodes(bus, codec, clock, self._send)     # heartbeats, NMT states

    # -- lifecycle ----------------------------------------------------------------------
    @property
    def listener(self) -> can.Listener:
        return self._listener

    def start_hardware(self) -> None:
        for board in BOARDS:
            self.nodes.start(board, boot=True)
        # the emulated boards' own frame: their time scale, for a robot to compare with its own
        scale = min(max(self.clock.scale, 0.001), 100_000.0)
        self._sim_clock = self.clock.send_periodic(self.bus, self.codec.encode("SIM_Clock", TimeScale=scale),
                                                   self.codec.cycle_s("SIM_Clock"))
        self._ticker = self.clock.start_ticker("lab-hardware", self._tick, TICK_S)

    def stop_hardware(self) -> None:
        if self._ticker is not None:
            self._ticker.stop()
            self._ticker = None
        if self._sim_clock is not None:
            self._sim_clock.stop()
            self._sim_clock = None
        self.nodes.stop_all()

    # -- fault injection ----------------------------------------------------------------
    def silence(self, board: str, silent: bool = True) -> None:
        """Stop (or resume) everything ``board`` sends, heartbeat included."""
        with self.lock:
            if silent:
                self.faults.silent.add(board)
                self.nodes.stop(board)
            else:
                self.faults.silent.discard(board)
                if not self.nodes.beating(board):
                    self.nodes.start(board)

    def reboot(self, board: str) -> None:
        """The board restarts: what it was doing stops (the base's motors), a boot-up
        heartbeat, then operational again."""
        with self.lock:
            if board == "BASE":
                self._halt("the base restarted")
                self.nav = "idle"
            self.nodes.stop(board)
            self.nodes.start(board, boot=True)
        self.wake()

    def set_faulty(self, board: str, faulty: bool = True) -> None:
        """The board reports a fault (a CiA 301 emergency, generic error), or its end."""
        with self.lock:
            (self.faults.faulty.add if faulty else self.faults.faulty.discard)(board)
            self._send(self.codec.encode(f"{board}_Emergency", ErrorCode=GENERIC_ERROR if faulty else 0,
                                         ErrorRegister=1 if faulty else 0, Manufacturer=0))
        self.wake()

    def stall_charging(self, stalled: bool = True) -> None:
        with self.lock:
            self.faults.stall_charging = stalled
            if self._battery is None:
                pass                                  # no level to stall
            elif stalled:
                self.world.level_rate_fault[self._battery] = 0.0
            else:
                self.world.level_rate_fault.pop(self._battery, None)
        self.wake()

    def send_garbage(self, n: int) -> None:
        """``n`` frames the robot must count and drop: unknown ids, wrong lengths, bad values."""
        for msg in board_io.garbage_frames(self.codec, self.rng, n):
            self._send(msg)

    # -- commands (the notifier's thread) ------------------------------------------------
    def on_command(self, name: str, values: dict[str, Any]) -> None:
        with self.lock:
            if name == "PC_Heartbeat":
                if values["NodeState"] == "operational":
                    self.last_pc_heartbeat = self.clock.bus_now()
            elif name == "NMT_Command":
                self._nmt(str(values["Command"]), int(values["NodeId"]))
            elif name == "BASE_Command" and self._listening("BASE"):
                self._base_command(values)
                self.wake()
            elif name == "IR_Send" and self._listening("IR"):
                self._ir_command(values)
                self.wake()

    def _listening(self, board: str) -> bool:
        """Whether ``board`` takes commands: operational (CiA 301: no PDOs otherwise), not
        silenced or deaf by a fault."""
        return self.nodes.operational(board) and board not in self.faults.silent | self.faults.deaf

    def _nmt(self, command: str, node: int) -> None:
        """A CiA 301 NMT command (``board_nodes``): a reset reboots the board; the base halts
        on leaving operational."""
        for board, state in list(self.nodes.commanded(command, node, self.faults.silent)):
            if state == RESET:
                self.reboot(board)
                continue
            if board == "BASE" and state != OPERATIONAL:
                self._halt(f"NMT {command}")
            self.nodes.enter(board, state)
        self.wake()

    def truth(self) -> PhaseMetrics:
        """The world's own metrics so far (its truth: the levels themselves, not what the
        boards read), caught up to the clock's time."""
        with self.lock:
            self._catch_up(self.clock.now())
            return self.world.metrics.mark()

    def wake(self) -> None:
        """The world may have changed (a command, an injected fault, a test's hand): step
        the physics at once rather than at the next planned change."""
        if self._ticker is not None:
            self._ticker.wake()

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
            action = self._go_to.get(int(values["Target"])) if command == "go_to" else self._dance
            if action is None or not self._begin(action):
                self.base_ack = "refused"
            else:
                self.base_ack = "accepted"
                if action in self._charges:
                    self._charged_at = int(values["Target"])
                self.nav = "dancing" if command == "dance" else "moving"
                activity = self.world.activity
                if command == "go_to" and self.faults.fail_next_navigation and isinstance(activity, Activity):
                    self.faults.fail_next_navigation = False
                    self._navigation_fails_at = self.clock.now() + activity.action.duration_s / 2
                elif command == "go_to" and self.faults.lose_next_navigation:
                    self.faults.lose_next_navigation = False        # it goes nowhere, saying "moving"
                    self.world.cancel("the base lost its way")
                    self.world.take_finished()
        self._publish_base(self.readings(), force=True)

    def _ir_command(self, values: dict[str, Any]) -> None:
        ok = "IR" not in self.faults.refuse
        self._send(self.codec.encode("IR_Ack", Seq=values["Seq"], Result="ok" if ok else "error"))
        action = self._ir.get(int(values["Code"]))
        if ok and action is not None:
            # The code is emitted; whether the player reacts is the world's business.
            self._begin(action)

    def _begin(self, action: int) -> bool:
        self._catch_up(self.clock.now())
        act = self.world.activity
        if act is not None and act.stage == "until":
            # parked at the dock waiting for a full battery: a new command moves on
            self.world.cancel("superseded by a new command")
            self.world.take_finished()
        try:
            self.world.begin(action)
            return True
        except InfeasibleActionError:
            return False

    def _halt(self, reason: str) -> None:
        act = self.world.activity
        if isinstance(act, Activity) and act.action.index in self._base_actions and act.stage == "timed":
            self.world.cancel(reason)
            self.world.take_finished()
            self.nav = "halted"
        self._navigation_fails_at = None

    # -- physics (the clock's ticker) -----------------------------------------------------
    def _tick(self) -> float:
        with self.lock:
            self.step()
            return self.next_change()

    def step(self) -> None:
        """Advance the world to the clock's time and publish what changed."""
        now = self.clock.now()
        if self._navigation_fails_at is not None and now >= self._navigation_fails_at:
            self._catch_up(self._navigation_fails_at)
            self._navigation_fails_at = None
            if self.world.activity is not None and self.world.activity.stage == "timed":
                self.world.cancel("navigation failed")
                self.world.take_finished()
                self.nav = "failed"
        self._catch_up(now)
        if self.nav in ("moving", "dancing") and not self._pc_alive():
            self.watchdog_trips += 1
            self._halt("PC heartbeat missing")
        shown = self.readings()                # one reading of the world for all three boards
        self._publish_base(shown)
        self._publish_battery(shown.contact)
        self._publish_sound(shown.heard)

    def next_change(self) -> float:
        """Robot seconds until something the boards report may change: the world's next
        breakpoint, the battery's next reading, the next periodic status frame, the
        watchdog's deadline or an injected navigation failure."""
        world, clock = self.world, self.clock
        now, bus_now, scale = clock.now(), clock.bus_now(), clock.scale
        due = world.horizon()
        if self._battery is None:
            pass                       # no level the battery board reports
        elif self._gauged:             # the gauge's next sample
            gauge = world.gauges[self._battery]
            due = min(due, gauge.time(gauge.latest(world.t) + 1) - world.t)
        else:
            level = world.levels[self._battery]
            rate = world.level_rates()[self._battery]
            reading = board_io.battery_reading(level)
            if rate < 0:               # the reading steps down once the level is below it
                due = min(due, (level - reading + 2 * board_io.READING_SLACK) / -rate)
            elif rate > 0:             # ... and up once it is (nearly) at the next step
                due = min(due, (reading + board_io.READING - board_io.READING_SLACK - level) / rate)
        for name, (_, sent) in self._sent.items():
            if name.split("_", 1)[0] not in self.faults.silent:      # BASE_Status: the base's
                due = min(due, (sent + STATUS_PERIOD_S - bus_now) * scale)
        if self.nav in ("moving", "dancing") and self.last_pc_heartbeat is not None:
            due = min(due, (self.last_pc_heartbeat + WATCHDOG_S - bus_now) * scale + MIN_TICK_S)
        if self._navigation_fails_at is not None:
            due = min(due, self._navigation_fails_at - now)
        return max(due, MIN_TICK_S)

    def _catch_up(self, now: float) -> None:
        """Advance the world to ``now``, through every action that ends on the way."""
        while True:
            self.world.advance(now)
            self._collect()
            if self.world.t >= now - 1e-9:
                return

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
            if isinstance(act, Activity) and act.action.index in self._base_actions \
                    and self.nav in ("moving", "dancing"):
                if act.status == FAILED and act.reason == FAILED_BY_ITSELF:
                    self.nav = "failed"          # it did not get there (the world says so)
                else:
                    self.nav = "arrived" if self.nav == "moving" else "idle"
            self.world.take_finished()

    def readings(self) -> Readings:
        """What the boards report of the world as it is now: the place, the sound, the contact."""
        return self.wiring.readings(self.world.states, self._charged_at)

    def _publish(self, board: str, name: str, content: Any, force: bool, **signals: Any) -> None:
        if board in self.faults.silent or not self.nodes.operational(board):
            return
        now = self.clock.bus_now()
        last = self._sent.get(name)
        if force or last is None or last[0] != content or now - last[1] >= STATUS_PERIOD_S - 1e-9:
            self._sent[name] = (content, now)
            self._send(self.codec.encode(name, **signals))

    def _publish_base(self, shown: Readings, force: bool = False) -> None:
        loc = shown.location
        self._publish("BASE", "BASE_Status", (self.nav, loc, self.base_seq, self.base_ack), force,
                      NavState=self.nav, Location=loc, Seq=self.base_seq, Ack=self.base_ack)

    def _publish_battery(self, plugged: bool) -> None:
        world = self.world
        if self._battery is None:                    # no level wired: a full battery, always
            sample, level = 0, 100.0
        elif self._gauged:
            sample, level = world.latest_reading(self._battery)
        else:
            level = board_io.battery_reading(world.levels[self._battery])
            if level != self._read_level:
                self._read_level, self._samples = level, self._samples + 1
            sample = self._samples
        cutoff = world.inactive
        rate = 0.0 if self._battery is None else world.level_rates()[self._battery] * 60.0   # %/min
        current = max(min(rate, 30.0), -30.0)
        self._publish("BATTERY", "BATTERY_Status", (sample, level, plugged, cutoff), False,
                      Level=level, Voltage=22.0 + 0.05 * level, Current=current,
                      Charger="plugged" if plugged else "unplugged", Cutoff="on" if cutoff else "off",
                      Counter=sample % 256)

    def _publish_sound(self, heard: bool) -> None:
        db = self._heard_db if heard else self._quiet_db
        self._publish("IR", "IR_Sound", db, False, Level=db)

    def _send(self, msg: can.Message) -> None:
        with contextlib.suppress(can.CanError):  # a real board would retry; the robot notices
            self.bus.send(msg)
