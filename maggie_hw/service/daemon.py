"""``maggied``: the robot's decision loop as a systemd service.

perceive -> dominant motivation -> select -> run skill -> effects -> reward -> update, forever.
Every completed update is on disk before the next skill starts; every step is a row of the
decision log; the control socket lets an operator watch and steer; systemd hears READY once
the boards answer, WATCHDOG from the loop itself, and STATUS with what the robot is doing.
SIGTERM cancels the running skill, halts the base, writes a snapshot and exits 0.

It holds — finishes the running skill, starts no other, keeps serving the socket and the
watchdog — while an operator paused it or engaged the e-stop, while the state cannot be
written (disk full: tried again every second, resumed when it can be), while its bus is
being reopened, and while any board is not ready. One service per state directory (an
exclusive lock), one per socket (a live socket is never taken over).

The command (its options and exit status) is ``service.maggied``.
"""

from __future__ import annotations

import contextlib
import sys
import threading
import time
from typing import TYPE_CHECKING, Any

from maggie_hw import __version__
from maggie_hw.assembly.link import BusLink
from maggie_hw.assembly.session import assemble_robot
from maggie_hw.clock import make_clock
from maggie_hw.decision.agent import Agent
from maggie_hw.decision.model_based import ModelBasedPolicy
from maggie_hw.decision.observation import Observation
from maggie_hw.decision.policies import MODEL_BASED
from maggie_hw.errors import ConfigError, MaggieError
from maggie_hw.loop.experiment import told_of
from maggie_hw.loop.step import take_step
from maggie_hw.robot.env import ResetCancelled, RobotEnv
from maggie_hw.scenario import load_scenario
from maggie_hw.service.config import ServiceConfig
from maggie_hw.service.control import ControlServer
from maggie_hw.service.decision_log import StepRows
from maggie_hw.service.doors import Refusals
from maggie_hw.service.estop import EstopServer, estop_socket_path
from maggie_hw.service.holds import Hold, first_stop, holds
from maggie_hw.service.journal import LearningStore
from maggie_hw.service.notify import SystemdNotifier
from maggie_hw.service.pending import PendingWrites
from maggie_hw.service.plan_swaps import PlanSwaps, has_plan
from maggie_hw.service.requests import LoopRequests, carry_out, dispatch, tables_loaded
from maggie_hw.service.retention import Upkeep
from maggie_hw.service.state_dir import OpenState, open_state
from maggie_hw.service.status import robot_status, systemd_line
from maggie_hw.service.tally import Tally

if TYPE_CHECKING:
    from maggie_hw.service.dashboard import Dashboard
    from maggie_hw.service.foxglove_live import FoxgloveLive
    from maggie_hw.service.metrics import MetricsDoor

STATUS_EVERY_S = 0.25
HOLD_WALL_S = 0.05           # wall time of one pump while holding
BOARDS_TIMEOUT_S = 10.0      # for the boards to answer at start
FIRST_PLAN = "making the first plan"


class Service:
    """One robot's decision service: the configuration's world and prior, its state, its robot
    on a bus, the loop, and what an operator sees of them. The jobs it hands on: opening the
    state (``state_dir``), writing it (``pending``), model-based's plans (``plan_swaps``),
    why it holds (``holds``) and the operator's requests (``requests``)."""

    def __init__(self, cfg: ServiceConfig, fresh: bool = False, hours: float | None = None,
                 print_updates: bool = False) -> None:
        self.cfg = cfg
        self.fresh = fresh
        self.stop_after_s = None if hours is None else hours * 3600.0
        self.print_updates = print_updates
        # what the learner is told, and the world the emulated lab is (the prior, unless named)
        self.prior = load_scenario(cfg.scenario, cfg.personality, (cfg.source, cfg.text))
        self.world = self.prior
        if cfg.world is not None:
            if cfg.hardware != "sim":
                raise ConfigError(f"{cfg.source}: world names the emulated lab's scenario: it needs "
                                  "hardware = \"sim\" (the real robot lives in the real world)")
            self.world = load_scenario(cfg.world)
            try:
                told_of(self.world, self.prior)
            except MaggieError as exc:
                raise ConfigError(f"{cfg.source}: world {cfg.world!r}: {exc}") from None
        self.stop = threading.Event()
        self.paused = threading.Event()
        self._estop_early = threading.Event()       # an e-stop asked for before the robot was up
        self.notifier = SystemdNotifier()
        self.loop_requests = LoopRequests()
        self._status_lock = threading.Lock()
        self._status: dict[str, Any] = {"state": "starting"}
        self._last_status = 0.0
        self._tell_boards = False
        self.tally = Tally()                            # what the metrics count this life
        self.metrics: MetricsDoor | None = None
        self.live: FoxgloveLive | None = None
        self._board_lines = Refusals("board", verb="")     # one line per board and state, a minute apart
        self.env: RobotEnv | None = None
        self.link: BusLink | None = None
        self.dashboard: Dashboard | None = None
        self.dashboard_error = ""       # why the dashboard configured is not served
        self._holding = False           # the loop is holding, no skill runs
        self._first_plan = False        # model-based is making the first plan
        self._rows = StepRows(self.prior)
        self.plans = PlanSwaps(self.prior, cfg.seed) if cfg.policy == MODEL_BASED else None
        if self.plans is not None:
            self.plans.on_swap = self._plan_swapped
        self.pending: PendingWrites | None = None

    # -- the loop ---------------------------------------------------------------------------
    def run(self) -> int:
        state = self._open_state()
        agent, store, log = self.agent, self.store, self.log = state.agent, state.store, state.log
        pending = self.pending = PendingWrites(store, log)
        self.upkeep = Upkeep(self.cfg.state_dir, self.cfg.retention, store.segment)
        self.upkeep.prune(state.robot_s)
        print(f"maggied {__version__}: scenario {self.prior.name}, policy {agent.policy.name}, "
              + (f"resumed at update {store.progress.updates} ({store.replayed} replayed from the journal), "
                 if store.progress.updates or store.loads else "a new state, ") +
              f"phase {agent.phase}{'' if self.plans is None else self.plans.in_use(agent.policy, store)}",
              flush=True)
        control = ControlServer(self.cfg.socket, self._handle_request)
        estop = EstopServer(estop_socket_path(self.cfg.socket), self.engage_estop)
        try:
            with contextlib.ExitStack() as stack:
                stack.callback(state.lock.release)
                stack.callback(store.close)
                stack.callback(log.close)
                control.start_serving()
                stack.callback(control.stop_serving)
                estop.start_serving()
                stack.callback(estop.stop_serving)
                if self.cfg.dashboard is not None:
                    self.dashboard = self._serve_dashboard(control)
                    if self.dashboard is not None:
                        stack.callback(self.dashboard.stop_serving)
                if self.cfg.metrics is not None:
                    self.metrics = self._serve_metrics()
                    if self.metrics is not None:
                        stack.callback(self.metrics.stop_serving)
                if self.cfg.foxglove is not None:
                    self.live = self._serve_foxglove()
                    if self.live is not None:
                        stack.callback(self.live.stop)
                if self.plans is not None:
                    stack.callback(self.plans.close)
                env = self.env = self._open_robot(stack)
                if self._estop_early.is_set():
                    env.engage_estop()              # asked for before the robot was up
                env.on_pump = self._on_pump
                if self.stop.is_set():
                    env.request_cancel("service stopping")
                try:
                    obs, _ = env.reset(timeout_s=BOARDS_TIMEOUT_S, start_s=state.robot_s)
                except ResetCancelled:
                    print("maggied: stopped before the boards were ready", flush=True)
                    return 0
                self._start_planning(env)
                obs = env.observation()
                self._publish(obs)
                self.notifier.ready(systemd_line(self.status_now()))
                print("maggied: ready", flush=True)
                env.board_news.clear()                  # the boards coming up: said by "ready"
                self._tell_boards = True
                self._loop(env, agent, store, pending, obs)
                pending.finish()
                self.notifier.stopping()
        finally:
            self.notifier.close()
        print(f"maggied: stopped at update {store.progress.updates}", flush=True)
        return 0

    def _open_state(self) -> OpenState:
        policy = self.cfg.policy if self.plans is None else self.plans.policy()
        return open_state(self.cfg, self.prior, policy, self.fresh, self.print_updates)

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

    def _serve_dashboard(self, control: ControlServer) -> Dashboard | None:
        """The operator's page, a second door to the control socket's dispatcher — or None,
        with a warning, where it cannot be served: the robot does not need a browser to run
        (and a port another program holds is no reason for systemd to give up on it)."""
        from maggie_hw.service.dashboard import Dashboard  # aiohttp, only when it is on
        from maggie_hw.service.tokens import load_or_make

        assert self.cfg.dashboard is not None
        s = self.prior
        about = {"scenario": s.name, "policy": self.agent.policy.name, "secure": s.secure,
                 "ideal": s.wellbeing_ideal, "saturation": {d.name: d.saturation for d in s.drives}}
        try:
            dashboard = Dashboard(self.cfg.dashboard, load_or_make(self.cfg.state_dir, self.cfg.socket),
                                  control.dispatch, about, self.cfg.max_viewers,
                                  hosts=self.cfg.dashboard_hosts)
            dashboard.start_serving()
        except MaggieError as exc:
            self.dashboard_error = str(exc)
            print(f"maggied: warning: {exc}; running without the dashboard", file=sys.stderr, flush=True)
            return None
        print(f"maggied: dashboard at {dashboard.url} (`maggie console dashboard-url` gives its "
              "address with the operator's token)", flush=True)
        return dashboard

    def _serve_metrics(self) -> MetricsDoor | None:
        """Prometheus' /metrics (off without ``[maggied.metrics]``); like the dashboard, a
        warning and the robot runs on when it cannot be served."""
        from maggie_hw.service.metrics import MetricsDoor, RobotCollector
        from maggie_hw.service.tokens import load_or_make

        assert self.cfg.metrics is not None
        collector = RobotCollector(self.status_now, self.tally, self.cfg.state_dir,
                                   lambda: self.store.journal_path)
        try:
            door = MetricsDoor(self.cfg.metrics, collector, load_or_make(self.cfg.state_dir, self.cfg.socket),
                               hosts=self.cfg.dashboard_hosts)
            door.start_serving()
        except MaggieError as exc:
            print(f"maggied: warning: {exc}; running without the metrics", file=sys.stderr, flush=True)
            return None
        print(f"maggied: metrics at {door.url}metrics" if not door.url.startswith("unix:")
              else f"maggied: metrics at {door.url} (GET /metrics)", flush=True)
        return door

    def _serve_foxglove(self) -> FoxgloveLive | None:
        """The robot's channels live in Foxglove (off without ``[maggied.foxglove]``); a
        warning and the robot runs on when it cannot be served."""
        from maggie_hw.service.foxglove_live import FoxgloveLive

        assert self.cfg.foxglove is not None
        s = self.prior
        named = {"drives": {d.name: 0.0 for d in s.drives}, "motivations": dict.fromkeys(s.motivations, 0.0),
                 "levels": {lv.name: 0.0 for lv in s.levels}, "states": {o.name: "" for o in s.objects}}
        example = {**named, **{f"{k}_after": v for k, v in named.items() if k != "motivations"}}
        try:
            live = FoxgloveLive(self.cfg.foxglove, {"scenario": s.name}, example)
            live.start()
        except MaggieError as exc:
            print(f"maggied: warning: {exc}; running without Foxglove", file=sys.stderr, flush=True)
            return None
        print(f"maggied: foxglove at {live.url} (Foxglove: open a connection, Foxglove WebSocket)",
              flush=True)
        return live

    def _open_robot(self, stack: contextlib.ExitStack) -> RobotEnv:
        """The robot on its bus — kept by a BusLink that reopens it when its reads keep
        failing, polled by ``_on_pump`` — in the world it lives in: with sim hardware the
        emulated lab's (``world``), on the real robot the real one. Foxglove, if it is on,
        hears every frame, both ways."""
        cfg = self.cfg
        clock = make_clock(cfg.time_scale)
        frames = None if self.live is None else self.live.frames(clock.now)
        robot = stack.enter_context(assemble_robot(
            self.world, clock, cfg.seed, None if cfg.hardware == "sim" else cfg.bus, keep_bus=True,
            listeners=None if frames is None else [frames], sent_to=None if frames is None else frames.sent))
        if frames is not None:
            frames.bind(robot.env.robot_time_at)
        self.link = robot.link
        return robot.env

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
                if self.live is not None:               # as the decision log has it
                    self.live.step({**row, "id": pending.log.next_id - 1})
                self.upkeep.after_step(pending.log, store.segment, store.progress.updates, env.time_s)
            obs = step.after
            self._publish(obs)

    def _holds(self, env: RobotEnv, pending: PendingWrites) -> bool:
        """Whether no skill may start now: the service's own holds, the operator's pause or
        e-stop."""
        pending.try_again()
        return first_stop(self._holds_now()) is not None or self.paused.is_set() or env.estop.is_set()

    def _holds_now(self) -> list[Hold]:
        env, plans = self.env, self.plans
        return holds(None if self.pending is None else self.pending.error,
                     None if plans is None else plans.error,
                     plans is None or has_plan(self.agent.policy),
                     self.link, None if env is None else env.health)

    # -- status (loop thread) -----------------------------------------------------------------
    def _on_pump(self) -> None:
        self.notifier.watchdog()
        if self.env is not None:
            for surprise in self.env.surprises.take_new():
                print(f"maggied: the world did what the scenario says it cannot: {surprise} (at robot "
                      f"time {self.env.time_s:.0f} s; counted in the status and the decision log)",
                      file=sys.stderr, flush=True)
            while self.env.board_news:                      # a board that changed, used or not
                news = self.env.board_news.popleft()
                if self._tell_boards:                       # (not the boards coming up at start)
                    self._board_lines.refuse(f"{news.board} {news.state}", news.detail)
        if self.link is not None and (change := self.link.poll()) is not None:
            print(f"maggied: {change.message}", file=sys.stderr, flush=True)
            self._last_status = 0.0                     # the status shows it at once
        requests = self.loop_requests.take()
        for request in requests:
            carry_out(request, self.agent, self.store)
        if requests and self.env is not None:
            self._publish(self.env.observation())   # the status shows the change at once
        for request in requests:
            request.done.set()
        if time.monotonic() - self._last_status >= STATUS_EVERY_S and self.env is not None:
            self._publish(self.env.observation())

    def _publish(self, obs: Observation) -> None:
        env = self._robot()
        self._last_status = time.monotonic()
        found = self._holds_now()
        status = {
            "state": self._state(found), **robot_status(env, self.agent, obs),
            "paused": self.paused.is_set(),
            "problem": self._problem(found),
            "bus": None if self.link is None else self.link.report(),
            "tables_loaded": tables_loaded(self.store),
            "model": None if self.plans is None else self.plans.status(self.store),
            "doors": self._doors(),
        }
        with self._status_lock:
            self._status = status
        self.notifier.status(systemd_line(status))

    def _doors(self) -> dict[str, str | None]:
        """Where each door of the service is served (None: off, or it could not be)."""
        return {"dashboard": None if self.dashboard is None else self.dashboard.url,
                "metrics": None if self.metrics is None else self.metrics.url,
                "foxglove": None if self.live is None else self.live.url}

    def _plan_swapped(self, entry: dict[str, Any]) -> None:
        self.tally.plan(float(entry.get("seconds") or 0.0))
        if self.live is not None:
            self.live.mark(entry)

    def _state(self, found: list[Hold] | None = None) -> str:
        """estop; making the first plan; disk full (or state not writable), bus down, waiting
        for boards — holds the service keeps by itself; pausing until the running skill has
        ended, then paused; running. Never running while a board is not ready."""
        if self.env is not None and self.env.estop.is_set():
            return "estop"
        if self._first_plan:
            return FIRST_PLAN
        if (hold := first_stop(self._holds_now() if found is None else found)) is not None:
            return hold.state
        if self.paused.is_set():
            return "paused" if self._holding else "pausing"
        return "running"

    def _problem(self, found: list[Hold] | None = None) -> str | None:
        """What keeps the service from running, in words (None when nothing does)."""
        found = self._holds_now() if found is None else found
        return found[0].problem if found else None

    def _robot(self) -> RobotEnv:
        if self.env is None:
            raise MaggieError("the robot is still starting")
        return self.env

    # -- what a request reaches (the sockets' threads) ---------------------------------------
    def _handle_request(self, req: dict[str, Any]) -> dict[str, Any]:
        return dispatch(self, req)

    def status_now(self) -> dict[str, Any]:
        with self._status_lock:
            return dict(self._status)

    def engage_estop(self) -> None:
        """The e-stop, from either socket's thread: at once on the robot, or — before the
        robot is up — as soon as it is."""
        self._estop_early.set()
        env = self.env
        if env is not None:
            env.engage_estop()

    def release_estop(self) -> None:
        self._robot().release_estop()
        self._estop_early.clear()
