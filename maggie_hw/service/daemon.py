"""``maggied``: the robot's decision loop as a systemd service.

perceive -> dominant motivation -> select -> run skill -> effects -> reward -> update, forever.
Every completed update is on disk before the next skill starts; every step is a row of the
decision log; the control socket lets an operator watch and steer; systemd hears READY once
the boards answer, WATCHDOG from the loop itself, and STATUS with what the robot is doing.
SIGTERM cancels the running skill, halts the base, writes a snapshot and exits 0.

Its first duty is the e-stop: the state directory's latch (``state.estop_latch``) is read before
anything else, and the e-stop's socket and the control socket are served before the journal
is opened and before the boards are up; a service that starts latched starts held, says so
first, and stops the base as soon as it can reach it. It holds — finishes the running skill,
starts no other, keeps serving the sockets and the watchdog — while an operator paused it or
engaged the e-stop, while the state cannot be written (disk full: tried again every second,
resumed when it can be), while its bus is being reopened, and while any board is not ready.
One service per state directory (an exclusive lock), one per socket (a live socket is never
taken over).

The doors a crowd can reach — the dashboard, the metrics, Foxglove — run in a process of
their own (``doors.process``), started and watched from this loop and fed one way
(``doors.supervisor``): nothing done at them can cost the robot a board or a skill.

The command (its options and exit status) is ``service.maggied``.
"""

from __future__ import annotations

import contextlib
import logging
import threading
import time
from collections.abc import Callable
from typing import Any

import can

from maggie_hw.assembly.frame_log import GuardedLog, open_frame_log, sent_to_all
from maggie_hw.assembly.link import BusLink
from maggie_hw.assembly.session import assemble_robot
from maggie_hw.clock import make_clock
from maggie_hw.decision.agent import Agent
from maggie_hw.decision.model_based import ModelBasedPolicy
from maggie_hw.decision.observation import Observation
from maggie_hw.decision.policies import MODEL_BASED
from maggie_hw.errors import MaggieError
from maggie_hw.loop.step import take_step
from maggie_hw.robot.env import ResetCancelled, RobotEnv
from maggie_hw.service.config import ServiceConfig, prior_and_world
from maggie_hw.service.core.commands import LoopRequests, carry_out, dispatch, tables_loaded
from maggie_hw.service.core.counters import Tally
from maggie_hw.service.core.holds import Hold, ServiceState, first_stop, holds, service_state
from maggie_hw.service.core.operator import OperatorActs
from maggie_hw.service.core.pending import PendingWrites
from maggie_hw.service.core.plan_swaps import PlanSwaps, has_plan
from maggie_hw.service.core.robot_news import RobotNews
from maggie_hw.service.core.status import VERSIONED, robot_status, start_line, systemd_line
from maggie_hw.service.doors.control import ControlServer
from maggie_hw.service.doors.estop import EstopServer, estop_socket_path
from maggie_hw.service.doors.limits import Refusals
from maggie_hw.service.doors.supervisor import DoorsProcess, doors_plan
from maggie_hw.service.doors.tokens import Tokens, load_or_make
from maggie_hw.service.notify import SystemdNotifier
from maggie_hw.service.state.learning_store import LearningStore
from maggie_hw.service.state.opening import OpenState, lock_state, open_state
from maggie_hw.service.state.retention import Upkeep
from maggie_hw.service.state.robot_time import RobotTimeMark
from maggie_hw.service.state.step_rows import StepRows

logger = logging.getLogger(__name__)
STATUS_EVERY_S = 0.25
HOLD_WALL_S = 0.05           # wall time of one pump while holding


class Service:
    """One robot's decision service: the configuration's world and prior, its state, its robot
    on a bus, the loop, and what an operator sees of them. The jobs it hands on: opening the
    state (``state.opening``), writing it (``core.pending``), model-based's plans
    (``core.plan_swaps``), why it holds (``core.holds``), the operator's commands
    (``core.commands``) and the doors process (``doors.supervisor``)."""

    def __init__(self, cfg: ServiceConfig, fresh: bool = False, hours: float | None = None,
                 on_durable: Callable[[int], None] | None = None, can_log: str | None = None) -> None:
        self.cfg = cfg
        self.fresh = fresh
        self.stop_after_s = None if hours is None else hours * 3600.0
        self.on_durable = on_durable             # told of each update once it is on disk
        self.can_log = can_log
        self.prior, self.world = prior_and_world(cfg)
        self.stop = threading.Event()
        self.acts = OperatorActs(cfg.state_dir, logger.warning)      # the e-stop's latch, the pause
        self.estop, self.paused = self.acts.estop, self.acts.paused
        self.mark = RobotTimeMark(cfg.state_dir, cfg.time_scale)
        self.robot_s: float | None = None           # where robot time stands before the robot is up
        self.notifier = SystemdNotifier()
        self.loop_requests = LoopRequests()
        self._status_lock = threading.Lock()
        self._status: dict[str, Any] = {"state": ServiceState.STARTING}
        self._last_status = 0.0
        self.tally = Tally()                            # what the metrics count this life
        self.doors: DoorsProcess | None = None
        self.tokens: Tokens | None = None
        # surprises, the boards' clock and states: one line per board and state, a minute apart
        self.news = RobotNews(Refusals("board", verb="").refuse)
        self.env: RobotEnv | None = None
        self.link: BusLink | None = None
        self._holding = False           # the loop is holding, no skill runs
        self._first_plan = False        # model-based is making the first plan
        self._rows = StepRows(self.prior)
        self.plans = PlanSwaps(self.prior, cfg.seed) if cfg.policy == MODEL_BASED else None
        if self.plans is not None:
            self.plans.on_swap = self._plan_swapped
        self.pending: PendingWrites | None = None
        self.resumed_at: int | None = None              # the journal's update count, once it is read

    @property
    def ready(self) -> bool:
        """The robot is up: its state open, its boards answering."""
        return self.env is not None and self.env.started

    # -- the loop ---------------------------------------------------------------------------
    def run(self) -> int:
        lock = lock_state(self.cfg)
        with contextlib.ExitStack() as stack:
            for close in (lock.release, self.notifier.close, self.mark.close):
                stack.callback(close)
            self.acts.read_latch()                  # the first word: latched or not
            self._publish_starting()
            for server in (ControlServer(self.cfg.socket, lambda req: dispatch(self, req)),
                           EstopServer(estop_socket_path(self.cfg.socket), self.engage_estop)):
                server.start_serving()              # before the journal: an e-stop is taken now
                stack.callback(server.stop_serving)
            state = self._open_state(lock)
            agent, store, log = self.agent, self.store, self.log = state.agent, state.store, state.log
            for close in (store.close, log.close):
                stack.callback(close)
            self.robot_s, self.resumed_at = state.robot_s, store.progress.updates
            self.acts.latch.know_robot_time(state.robot_s)
            pending = self.pending = PendingWrites(store, log)
            self.upkeep = Upkeep(self.cfg.state_dir, self.cfg.retention, store.segment)
            self.upkeep.prune(state.robot_s)
            logger.info(start_line(self.prior, agent, store, "" if self.plans is None
                                   else self.plans.in_use(agent.policy, store)), extra=VERSIONED)
            self._start_doors(stack)
            self._publish_starting()                # the state's counts, before the boards
            if self.plans is not None:
                stack.callback(self.plans.close)
            env = self._open_robot(stack, state.robot_s)
            if self.stop.is_set():
                env.request_cancel("service stopping")
            try:
                obs, _ = env.reset(timeout_s=self.cfg.boards_timeout_s, start_s=state.robot_s)
            except ResetCancelled:
                logger.info("stopped before the boards were ready")
                return 0
            if self.estop.is_set():
                env.drivers.base.halt()              # the boards are up: the base hears it now
            self._start_planning(env)
            obs = env.observation()
            self._publish(obs)
            self.notifier.ready(systemd_line(self.status_now()))
            logger.info("ready")
            env.board_news.clear()                  # the boards coming up: said by "ready"
            self.news.tell_boards = True
            self._loop(env, agent, store, pending, obs)
            self.mark.settle(env.time_s)            # robot time goes on from here, held or not
            pending.finish()
            self.notifier.stopping()
        logger.info(f"stopped at update {store.progress.updates}")
        return 0

    def _open_state(self, lock: Any) -> OpenState:
        policy = self.cfg.policy if self.plans is None else self.plans.policy()
        return open_state(self.cfg, lock, self.prior, policy, self.fresh, self.on_durable)

    def _start_planning(self, env: RobotEnv) -> None:
        """Hand the planning process what the robot has lived through; with no plan yet (a
        fresh state), wait for the first — pumping the bus and the watchdog meanwhile."""
        policy = self.agent.policy
        if self.plans is None or not isinstance(policy, ModelBasedPolicy):
            return
        self._first_plan = not policy.plan.index          # what the status says meanwhile
        try:
            self.plans.start(policy, self.store, lambda: env.pump(env.clock.scale * HOLD_WALL_S),
                             self.stop.is_set)
        finally:
            self._first_plan = False

    def _start_doors(self, stack: contextlib.ExitStack) -> None:
        """The doors process, for the doors the configuration opens (none: no process)."""
        cfg = self.cfg
        if cfg.dashboard is not None or cfg.metrics is not None:
            self.tokens = load_or_make(cfg.state_dir, cfg.socket)
        plan = doors_plan(cfg, self.prior, self.agent.policy.name, self.tokens)
        if not plan.any_door:
            return
        self.doors = DoorsProcess(plan)
        self.doors.start()
        stack.callback(self.doors.stop)

    def _open_robot(self, stack: contextlib.ExitStack, robot_s: float) -> RobotEnv:
        """The robot on its bus — kept by a BusLink that reopens it when its reads keep
        failing, polled by ``_on_pump`` — in the world it lives in: with sim hardware the
        emulated lab's (``world``), on the real robot the real one; its e-stop the latch's.
        Foxglove (and a frame log), if on, hear every frame, both ways."""
        cfg = self.cfg
        clock = make_clock(cfg.time_scale)
        logs: list[GuardedLog] = []
        if self.doors is not None and self.doors.frames is not None:
            logs.append(GuardedLog(self.doors.frames, "foxglove", clock.now,
                                   said_as="warning: foxglove's /can channels"))
        if self.can_log is not None:
            logs.append(open_frame_log(self.can_log, clock.now,
                                       said_as=f"warning: --can-log {self.can_log}"))

        robot = stack.enter_context(assemble_robot(
            self.world, clock, cfg.seed, None if cfg.hardware == "sim" else cfg.bus, keep_bus=True,
            listeners=list[can.Listener](logs) or None, sent_to=sent_to_all(logs)))
        env = robot.env
        for log in logs:
            log.bind(env.robot_time_at)
        env.resume_at(robot_s)
        env.estop = self.estop                  # one e-stop: set by a socket's thread, read by the loop
        env.on_pump = self._on_pump
        self.link = robot.link
        self.env = env
        if self.estop.is_set():
            env.engage_estop()                  # latched, or engaged before the robot was up
        return env

    def _loop(self, env: RobotEnv, agent: Agent, store: LearningStore, pending: PendingWrites,
              obs: Observation) -> None:
        explore_h = self.prior.personality.explore.hours
        began = env.time_s                  # --hours counts from here, not from the state's start
        while not self.stop.is_set():
            if self.stop_after_s is not None and env.time_s - began >= self.stop_after_s:
                break
            if self.plans is not None and isinstance(agent.policy, ModelBasedPolicy):
                self.plans.swap(agent.policy, store)
            if self._holds(env, pending):
                self._holding = True
                env.pump(env.clock.scale * HOLD_WALL_S)
                obs = env.observation()
                continue
            self._holding = False
            step = take_step(env, agent, obs)
            phase, update = step.phase, step.update
            explore_s = store.progress.explore_s + (step.info["duration_s"] if phase == "explore" else 0.0)
            robot_s = env.time_s
            if self.cfg.auto_exploit and phase == "explore" and explore_s >= explore_h * 3600.0:
                agent.set_phase("exploit")
            row = self._rows.row(step, step.start.time_s)
            self.tally.skill(row["action"], row["status"])
            if update is not None:
                pending.add(row, (update, agent.phase, explore_s, robot_s))
            else:
                pending.add(row, None)
                store.progress.explore_s, store.progress.robot_s = explore_s, robot_s
                if agent.phase != phase:
                    store.try_snapshot(phase=agent.phase)
            if not pending.write():
                self._publish(env.observation())        # the status says so at once
            else:
                if self.doors is not None:              # as the decision log has it
                    self.doors.publish("step", {**row, "id": pending.log.next_id - 1})
                self.upkeep.after_step(pending.log, store.segment, store.progress.updates, env.time_s)
            obs = step.after
            self._publish(obs)

    def _holds(self, env: RobotEnv, pending: PendingWrites) -> bool:
        """Whether no skill may start now: the service's own holds, the operator's pause or
        e-stop."""
        pending.try_again()
        return first_stop(self._holds_now()) is not None or self.paused.is_set() or self.estop.is_set()

    def _holds_now(self) -> list[Hold]:
        env, plans = self.env, self.plans
        return holds(None if self.pending is None else self.pending.error,
                     None if plans is None else plans.error,
                     plans is None or has_plan(self.agent.policy),
                     self.link, None if env is None else env.health)

    # -- status (loop thread) -----------------------------------------------------------------
    def _on_pump(self) -> None:
        self.notifier.watchdog()
        env = self.env
        if env is not None:
            self.news.say(env)
        if self.link is not None and (change := self.link.poll()) is not None:
            logger.warning(change.message)
            self._last_status = 0.0                     # the status shows it at once
        requests = self.loop_requests.take()
        for request in requests:
            carry_out(request, self.agent, self.store)
            if request.name == "phase" and "error" not in request.reply:
                self.acts.switched(request.arg, request.by, self._robot_now())
        if self.pending is not None:
            self.acts.write_to(self.pending.log, self._robot_now())
        if requests and env is not None:
            self._publish(env.observation())   # the status shows the change at once
        for request in requests:
            request.done.set()
        if self.doors is not None and not self.stop.is_set():     # (not started again as it stops)
            self.doors.poll()
            self.doors.hand_frames(self.mark.keep)
        if time.monotonic() - self._last_status >= STATUS_EVERY_S and env is not None:
            self._publish(env.observation())

    def _publish(self, obs: Observation) -> None:
        env = self._robot()
        self._last_status = time.monotonic()
        self.mark.keep(obs.time_s)                      # before anything says this robot time
        found = self._holds_now()
        status = {
            "state": service_state(self.estop.is_set(), self._first_plan, found, self.paused.is_set(),
                                   self._holding),
            **robot_status(env, self.agent, obs), **self.acts.status(),
            "problem": found[0].problem if found else None,
            "bus": None if self.link is None else self.link.report(),
            "boards_time_scale": self.news.boards_scale,     # (once judged, and said if wrong)
            "tables_loaded": tables_loaded(self.store),
            "model": None if self.plans is None else self.plans.status(self.store),
            "doors": DoorsProcess.said(self.doors),
        }
        self._set_status(status)
        self.notifier.status(systemd_line(status))

    def _publish_starting(self) -> None:
        """What the status says before the robot is up (a socket's thread may call it)."""
        if self.env is not None:
            return
        state = ServiceState.ESTOP if self.estop.is_set() else ServiceState.STARTING
        self._set_status({"state": state, **self.acts.status(),
                          "robot_s": self.robot_s, "problem": "starting: the state, then the boards",
                          "updates": self.resumed_at})

    def _set_status(self, status: dict[str, Any]) -> None:
        with self._status_lock:
            self._status = status
        if self.doors is not None:
            self.doors.publish("status", {"status": status, "counters": self.tally.counters()})

    def _plan_swapped(self, entry: dict[str, Any]) -> None:
        self.tally.plan(float(entry.get("seconds") or 0.0))
        if self.doors is not None:
            self.doors.publish("mark", entry)

    def _robot(self) -> RobotEnv:
        if self.env is None:
            raise MaggieError("the robot is still starting")
        return self.env

    def _robot_now(self) -> float | None:
        """Robot time now: the robot's once it is up, where the state left it before."""
        env = self.env
        return env.time_s if env is not None and env.started else self.robot_s

    # -- what a request reaches (the sockets' threads: ``requests.dispatch``) ------------------
    def status_now(self) -> dict[str, Any]:
        """The status the loop last published, with the e-stop and the pause as they are now
        (an e-stop answered is in the very next status, whatever the loop is doing)."""
        with self._status_lock:
            st = dict(self._status)
        st.update(self.acts.status())
        if st["estop"]:
            st["state"] = ServiceState.ESTOP
        return st

    def door(self, name: str) -> dict[str, Any] | None:
        """A door of the doors process, as it last said (waiting for its first word)."""
        return None if self.doors is None else self.doors.door(name, wait=True)

    def engage_estop(self, by: str) -> dict[str, Any]:
        """The e-stop, from any socket's thread, before or after the robot is up: the base
        halted at once, then the latch on disk, then the answer."""
        reply = self.acts.engage(by, self._robot_now(), self._halt)
        self._told()
        return reply

    def _halt(self) -> None:
        """The robot's e-stop, if the robot is there (read after the latch is set: a robot made
        meanwhile sees the latch as it starts)."""
        env = self.env
        if env is not None:
            env.engage_estop()

    def release_estop(self, by: str) -> None:
        self.acts.release(by, self._robot_now())
        self._told()

    def pause(self, by: str, on: bool) -> None:
        self.acts.pause(by, on, self._robot_now())
        self._told()

    def _told(self) -> None:
        """An operator's act: the status says it at once (the loop's next look, or now)."""
        self._last_status = 0.0
        self._publish_starting()
