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

Exit status: 0 stopped when told; 2 a configuration or state problem that a restart cannot
fix (one line on stderr says which file and what); 75 (EX_TEMPFAIL) the hardware cannot be
reached now, or the disk is full at start — the unit restarts on that, never on 2.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import signal
import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from maggie_hw import __version__
from maggie_hw.clock import make_clock, time_scale_problem
from maggie_hw.decision.agent import Agent, LearningUpdate
from maggie_hw.decision.model_based import ModelBasedPolicy, empty_plan
from maggie_hw.decision.observation import Observation
from maggie_hw.decision.policies import MODEL_BASED
from maggie_hw.decision.qtables import ObjectQTables
from maggie_hw.drivers.events import READY
from maggie_hw.errors import (
    ConfigError,
    HardwareUnavailable,
    MaggieError,
    StateAccessError,
    StateFileError,
    StateWriteError,
)
from maggie_hw.lab.link import UP, BusLink
from maggie_hw.lab.session import assemble_robot
from maggie_hw.loop.step import Step, take_step
from maggie_hw.robot.env import ResetCancelled, RobotEnv
from maggie_hw.scenario import load_scenario
from maggie_hw.scenario.structure import check_same_structure
from maggie_hw.service.config import ServiceConfig, load_config
from maggie_hw.service.control import ControlServer
from maggie_hw.service.decision_log import DecisionLog, StepRows
from maggie_hw.service.estop import EstopServer, estop_socket_path
from maggie_hw.service.journal import LearningStore
from maggie_hw.service.lock import StateLock
from maggie_hw.service.notify import SystemdNotifier
from maggie_hw.storage import FULL

if TYPE_CHECKING:
    from maggie_hw.planning.background import BackgroundPlanner, PlanReady
    from maggie_hw.service.dashboard import Dashboard

DECISION_LOG = "decisions.sqlite"
STATUS_EVERY_S = 0.25
RETRY_WALL_S = 1.0           # between tries of a state write that failed
HOLD_WALL_S = 0.05           # wall time of one pump while holding
BOARDS_TIMEOUT_S = 10.0      # for the boards to answer at start
RUNNING_AT_MOST = 0.99        # the progress a running skill may show
EXIT_USAGE = 2
EXIT_TEMPFAIL = 75           # sysexits.h EX_TEMPFAIL: try again later


class Service:
    def __init__(self, cfg: ServiceConfig, fresh: bool = False, hours: float | None = None,
                 print_updates: bool = False) -> None:
        self.cfg = cfg
        self.fresh = fresh
        self.stop_after_s = None if hours is None else hours * 3600.0
        self.print_updates = print_updates
        self.scenario = load_scenario(cfg.scenario, cfg.personality, (cfg.source, cfg.text))
        self.world = self.scenario
        if cfg.world is not None:
            if cfg.hardware != "sim":
                raise ConfigError(f"{cfg.source}: world names the emulated lab's scenario: it needs "
                                  "hardware = \"sim\" (the real robot lives in the real world)")
            self.world = load_scenario(cfg.world)
            try:
                check_same_structure(self.world, self.scenario)
            except MaggieError as exc:
                raise ConfigError(f"{cfg.source}: world {cfg.world!r}: {exc}") from None
        self.stop = threading.Event()
        self.paused = threading.Event()
        self._estop_early = threading.Event()       # an e-stop asked for before the robot was up
        self.notifier = SystemdNotifier()
        self._lock = threading.Lock()
        self._status: dict[str, Any] = {"state": "starting"}
        self._requests: list[tuple[str, Any, threading.Event, dict[str, Any]]] = []
        self._last_status = 0.0
        self.env: RobotEnv | None = None
        self.link: BusLink | None = None
        self.dashboard: Dashboard | None = None
        self._dashboard_error = ""      # why the dashboard configured is not served
        self._holding = False          # the loop is holding, no skill runs
        self._hold = ""                # why, when it is not the operator's pause or e-stop
        # state writes that failed and wait to be tried again: the rows first, then the update
        self._pending_rows: list[dict[str, Any]] = []
        self._rows = StepRows(self.scenario)
        self._pending_update: tuple[LearningUpdate, str, float, float] | None = None
        self.planner: BackgroundPlanner | None = None   # model-based's, in a process of its own
        self._ready: PlanReady | None = None            # a plan made, waiting to be swapped in
        self._planning_said: str | None = None
        self._plan_error: StateWriteError | None = None   # the plan made could not be written
        self._plan_retry_at = 0.0
        self._write_error: StateWriteError | None = None
        self._write_failed_at = 0.0
        self._next_retry = 0.0

    # -- state ----------------------------------------------------------------------------
    def _open_state(self) -> tuple[Agent, LearningStore, DecisionLog]:
        state_dir = Path(self.cfg.state_dir)
        prepare_state_dir(state_dir)
        self.state_lock = StateLock(state_dir)
        self.state_lock.acquire()
        try:
            return self._open_locked(state_dir)
        except BaseException:
            self.state_lock.release()           # (a process ends anyway; a caller in-process not)
            raise

    def _open_locked(self, state_dir: Path) -> tuple[Agent, LearningStore, DecisionLog]:
        probe = Agent(self.scenario, self._policy(), np.random.default_rng(0))
        store = LearningStore(state_dir, probe, self.cfg.snapshot_every)
        if self.print_updates:
            store.on_durable = lambda index: print(f"durable {index}", flush=True)
        if self.fresh and store.exists():
            try:
                moved = store.set_aside(time.strftime("%Y%m%dT%H%M%S"))
            except OSError as exc:
                raise StateAccessError(f"{state_dir}: cannot set the old state aside: "
                                       f"{exc.strerror}") from None
            print("maggied: --fresh: previous state kept as " + ", ".join(map(str, moved)),
                  file=sys.stderr)
        progress = store.open()
        if self.cfg.initial_tables is not None:
            if progress.updates or store.loads:
                print(f"maggied: resuming at update {progress.updates}; initial_tables "
                      f"({self.cfg.initial_tables}) starts a fresh state only", file=sys.stderr)
            else:
                try:
                    data, scratch = store.check_load(self.cfg.initial_tables)
                except StateFileError as exc:        # the configuration names a file that cannot be
                    raise ConfigError(f"{self.cfg.source}: initial_tables: {exc}") from None
                name = store.load(data, scratch, str(self.cfg.initial_tables))
                print(f"maggied: started from {self.cfg.initial_tables} (kept as {state_dir / name})",
                      file=sys.stderr)
        # A fresh random stream per life of the service, reproducible from seed and progress.
        probe.rng = np.random.default_rng([self.cfg.seed, progress.updates])
        if isinstance(probe.policy, ModelBasedPolicy):
            probe.policy.rng = np.random.default_rng([self.cfg.seed, progress.updates, 1])
        log = DecisionLog(state_dir / DECISION_LOG, self.scenario.name, policy=probe.policy.name)
        lost = log.forget_updates_from(progress.updates)
        if lost:
            print(f"maggied: {log.path}: {lost} step(s) whose update a crash kept from the journal "
                  "are marked so", file=sys.stderr)
        return probe, store, log

    def _policy(self) -> str | ModelBasedPolicy:
        """The configured policy; ``model-based`` with its planner in a separate process, and
        no plan until the journal (or the first plan made) gives it one."""
        if self.cfg.policy != MODEL_BASED:
            return self.cfg.policy
        # imported here: the planner's numerics (numba, scipy) are half a second of every start
        from maggie_hw.planning.background import BackgroundPlanner
        self.planner = BackgroundPlanner(self.scenario, np.random.SeedSequence([self.cfg.seed, 7]))
        return ModelBasedPolicy(self.scenario, self.planner, np.random.default_rng(0),
                                plan=empty_plan(len(self.planner.planned_actions)))

    def _start_planning(self, env: RobotEnv) -> None:
        """Hand the planning process what the robot has lived through; with no plan yet (a
        fresh state), wait for the first — pumping the bus and the watchdog meanwhile."""
        planner, policy = self.planner, self.agent.policy
        if planner is None or not isinstance(policy, ModelBasedPolicy):
            return
        if policy.plan.index:
            planner.plan(policy.experience, policy.plan)
            return
        print("maggied: model-based: making the first plan, from the scenario's numbers"
              + (f" and {len(policy.experience)} skills lived" if policy.experience else ""), flush=True)
        self._hold = "making the first plan"          # what the status says meanwhile
        try:
            wait = lambda: env.pump(env.clock.scale * HOLD_WALL_S)     # noqa: E731 -- bus, watchdog
            self._ready = planner.first_plan(policy.experience, wait, self.stop.is_set)
        finally:
            self._hold = ""
        self._swap_plan()

    def _swap_plan(self) -> None:
        """Between two skills: a plan the planning process made goes in, journaled first."""
        planner = self.planner
        if planner is None:
            return
        if self._ready is None:
            self._ready = planner.poll()
        if planner.failure and planner.failure != self._planning_said:
            print(f"maggied: model-based: {planner.failure}; the robot goes on with its plan",
                  file=sys.stderr, flush=True)
        self._planning_said = planner.failure
        ready = self._ready
        if ready is None or time.monotonic() < self._plan_retry_at:
            return
        try:
            entry = self.store.swap_plan(ready.plan, ready.made_from, ready.seconds, ready.estimates)
        except StateWriteError as exc:
            # tried again between two skills; with no plan at all yet, no skill starts meanwhile
            if self._plan_error is None:
                print(f"maggied: model-based: plan not written: {exc}; "
                      + ("holding: no skill starts until it is" if not self._has_plan()
                         else "the robot goes on with its plan")
                      + f" (tried every {RETRY_WALL_S:g} s)", file=sys.stderr, flush=True)
            self._plan_error, self._plan_retry_at = exc, time.monotonic() + RETRY_WALL_S
            return
        if self._plan_error is not None:
            print("maggied: model-based: the plan is written again; resuming", file=sys.stderr, flush=True)
        self._plan_error = None
        self._ready = None
        print(f"maggied: plan {entry['version']} swapped in at update {entry['at']} (made from "
              f"{ready.made_from} skills in {ready.seconds:.1f} s)", flush=True)

    # -- the loop ---------------------------------------------------------------------------
    def run(self) -> int:
        agent, store, log = self._open_state()
        self.agent, self.store, self.log = agent, store, log
        print(f"maggied {__version__}: scenario {self.scenario.name}, policy {agent.policy.name}, "
              f"resumed at update {store.progress.updates} ({store.replayed} replayed from the journal), "
              f"phase {agent.phase}{self._plan_in_use()}", flush=True)
        control = ControlServer(self.cfg.socket, self._handle_request)
        estop = EstopServer(estop_socket_path(self.cfg.socket), self._engage_estop)
        try:
            with contextlib.ExitStack() as stack:
                stack.callback(self.state_lock.release)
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
                if self.planner is not None:
                    stack.callback(self.planner.close)
                env = self.env = self._open_robot(stack)
                if self._estop_early.is_set():
                    env.engage_estop()              # asked for before the robot was up
                env.on_pump = self._on_pump
                if self.stop.is_set():
                    env.request_cancel("service stopping")
                try:
                    obs, _ = env.reset(timeout_s=BOARDS_TIMEOUT_S)
                except ResetCancelled:
                    print("maggied: stopped before the boards were ready", flush=True)
                    return 0
                self._start_planning(env)
                obs = env.observation()
                self._publish(obs)
                self.notifier.ready(self._status_line())
                print("maggied: ready", flush=True)
                self._loop(env, agent, store, log, obs)
                self._final_snapshot()
                self.notifier.stopping()
        finally:
            self.notifier.close()
        print(f"maggied: stopped at update {store.progress.updates}", flush=True)
        return 0

    def _serve_dashboard(self, control: ControlServer) -> Dashboard | None:
        """The operator's page, a second door to the control socket's dispatcher — or None,
        with a warning, where it cannot be served: the robot does not need a browser to run
        (and a port another program holds is no reason for systemd to give up on it)."""
        from maggie_hw.service.dashboard import Dashboard  # aiohttp, only when it is on
        from maggie_hw.service.tokens import load_or_make

        assert self.cfg.dashboard is not None
        s = self.scenario
        about = {"scenario": s.name, "policy": self.agent.policy.name, "secure": s.secure,
                 "ideal": s.wellbeing_ideal, "saturation": {d.name: d.saturation for d in s.drives}}
        try:
            dashboard = Dashboard(self.cfg.dashboard, load_or_make(self.cfg.state_dir, self.cfg.socket),
                                  control.dispatch, about, self.cfg.max_viewers)
            dashboard.start_serving()
        except MaggieError as exc:
            self._dashboard_error = str(exc)
            print(f"maggied: warning: {exc}; running without the dashboard", file=sys.stderr, flush=True)
            return None
        print(f"maggied: dashboard at {dashboard.url} (`maggie console dashboard-url` gives its "
              "address with the operator's token)", flush=True)
        return dashboard

    def _open_robot(self, stack: contextlib.ExitStack) -> RobotEnv:
        """The robot on its bus — kept by a BusLink that reopens it when its reads keep
        failing, polled by ``_on_pump`` — in the world it lives in: with sim hardware the
        emulated lab's (``world``), on the real robot the real one."""
        cfg = self.cfg
        robot = stack.enter_context(assemble_robot(
            self.world, make_clock(cfg.time_scale), cfg.seed, None if cfg.hardware == "sim" else cfg.bus,
            keep_bus=True))
        self.link = robot.link
        return robot.env

    def _loop(self, env: RobotEnv, agent: Agent, store: LearningStore, log: DecisionLog,
              obs: Observation) -> None:
        explore_h = self.scenario.personality.explore.hours
        start_robot = store.progress.robot_s - env.time_s
        began = env.time_s                  # --hours counts from here, not from the state's start
        while not self.stop.is_set():
            if self.stop_after_s is not None and env.time_s - began >= self.stop_after_s:
                break
            self._swap_plan()
            if self._holds(env, store, log):
                self._holding = True
                env.pump(env.clock.scale * HOLD_WALL_S)
                obs = env.observation()
                continue
            self._holding = False
            step = take_step(env, agent, obs)
            phase, update = step.phase, step.update
            explore_s = store.progress.explore_s + (step.info["duration_s"] if phase == "explore" else 0.0)
            robot_s = start_robot + env.time_s
            if self.cfg.auto_exploit and phase == "explore" and explore_s >= explore_h * 3600.0:
                agent.set_phase("exploit")
            # the row before the update: a crash between them leaves a row to mark, never a
            # durable update without its row
            self._pending_rows.append(self._row(step, start_robot + step.start.time_s))
            if update is not None:
                self._pending_update = (update, agent.phase, explore_s, robot_s)
            else:
                store.progress.explore_s, store.progress.robot_s = explore_s, robot_s
                if agent.phase != phase:
                    store.try_snapshot(phase=agent.phase)
            self._write_pending(store, log)
            obs = step.after
            self._publish(obs)

    def _holds(self, env: RobotEnv, store: LearningStore, log: DecisionLog) -> bool:
        """Whether no skill may start now; notes why in ``_hold`` (the status says it)."""
        if self._write_error is not None:
            now = time.monotonic()
            if now >= self._next_retry and not self._write_pending(store, log):
                self._next_retry = now + RETRY_WALL_S
            if self._write_error is not None:
                return True
        if self._plan_error is not None and not self._has_plan():
            self._hold = "disk full" if self._plan_error.disk_full else "state not writable"
            return True
        if self.link is not None and self.link.state != UP:
            self._hold = "bus down"
            return True
        waiting = {b: h for b, h in env.health.items() if h != READY}
        if waiting:
            self._hold = "waiting for boards"
            return True
        self._hold = ""
        return self.paused.is_set() or env.estop.is_set()

    def _has_plan(self) -> bool:
        """Not model-based, or model-based with a plan in use (not the empty one of a start)."""
        policy = self.agent.policy
        return not isinstance(policy, ModelBasedPolicy) or bool(policy.plan.index)

    def _write_pending(self, store: LearningStore, log: DecisionLog) -> bool:
        """Write the step's row and its update; on failure keep them and hold (True: all
        written)."""
        try:
            while self._pending_rows:
                log.record(self._pending_rows[0])
                self._pending_rows.pop(0)
            update, self._pending_update = self._pending_update, None
            if update is not None:
                store.append(*update)               # if this fails, the store keeps it pending
            else:
                store.retry()
        except StateWriteError as exc:
            if self._write_error is None:
                self._write_failed_at = time.monotonic()
                print(f"maggied: {'disk full' if exc.disk_full else 'cannot write'}: {exc}; holding: "
                      f"no skill starts until it is written (tried every {RETRY_WALL_S:g} s)",
                      file=sys.stderr, flush=True)
            self._write_error = exc
            self._hold = "disk full" if exc.disk_full else "state not writable"
            if self.env is not None:
                self._publish(self.env.observation())
            return False
        if self._write_error is not None:
            held = time.monotonic() - self._write_failed_at
            print(f"maggied: the state is written again after {held:.0f} s; resuming",
                  file=sys.stderr, flush=True)
            self._write_error = None
            self._hold = ""
        return True

    def _final_snapshot(self) -> None:
        store = self.store
        if store.pending is not None:
            print(f"maggied: update {store.progress.updates} could not be written ({self._write_error}); "
                  f"a restart resumes with the {store.progress.updates} updates on disk", file=sys.stderr)
            return
        store.try_snapshot()

    def _row(self, step: Step, robot_s: float) -> dict[str, Any]:
        """One decision-log row; ``robot_s`` is the step's start over all the service's lives."""
        return self._rows.row(step, robot_s)

    # -- status, requests (loop thread) -----------------------------------------------------
    def _on_pump(self) -> None:
        self.notifier.watchdog()
        if self.link is not None and (change := self.link.poll()) is not None:
            print(f"maggied: {change.message}", file=sys.stderr, flush=True)
            self._last_status = 0.0                     # the status shows it at once
        with self._lock:
            requests, self._requests = self._requests, []
        for name, arg, _, reply in requests:
            try:
                if name == "phase":
                    self.agent.set_phase(arg)
                    self.store.snapshot(phase=arg)
                    reply["phase"] = arg
                elif name == "save":
                    self.store.snapshot()
                    reply["saved"] = str(self.store.snapshot_path)
                    reply["updates"] = self.store.progress.updates
                elif name == "load":
                    # checked whole first; then copied, journaled and only then applied
                    source, fd = arg
                    try:
                        data, scratch = self.store.check_load(source, fd)
                    finally:
                        if fd is not None:
                            os.close(fd)
                    kept = self.store.load(data, scratch, str(source))
                    print(f"maggied: tables loaded from {source} at update {self.store.progress.updates} "
                          f"(kept as {kept})", file=sys.stderr, flush=True)
                    reply.update(self._tables_loaded() or {})
            except MaggieError as exc:
                reply["error"] = str(exc)
        if requests and self.env is not None:
            self._publish(self.env.observation())   # the status shows the change at once
        for _, _, done, _ in requests:
            done.set()
        now = time.monotonic()
        if now - self._last_status >= STATUS_EVERY_S and self.env is not None:
            self._publish(self.env.observation())

    def _robot(self) -> RobotEnv:
        if self.env is None:
            raise MaggieError("the robot is still starting")
        return self.env

    def _publish(self, obs: Observation) -> None:
        env, agent, s = self._robot(), self.agent, self.scenario
        self._last_status = time.monotonic()
        mots = agent.motivation.motivations(obs.drives, obs.states)
        run, skill = env.current, env.current_skill
        skill_info = None
        if run is not None and skill is not None:
            d = skill.spec.duration_s
            # a skill still running is not done, whatever its nominal length says (a charge
            # goes on until the battery is full)
            progress = min(RUNNING_AT_MOST, (env.clock.now() - skill.started) / d) if d > 0 else None
            skill_info = {"action": run.action, "state": run.state, "progress": progress}
        wb = agent.wellbeing.value(obs.drives)
        status = {
            "state": self._state(),
            "phase": agent.phase, "updates": agent.updates, "robot_s": obs.time_s,
            "drives": {d.name: v for d, v in zip(s.drives, obs.drives)},
            "motivations": dict(zip(s.motivations, mots)),
            "drive_motivation": {d.name: s.motivations[d.motivation] for d in s.drives},
            "dominant": s.inner_states[agent.inner_state(obs)],
            "states": s.state_names(obs.states), "skill": skill_info,
            "wellbeing": wb, "secure": s.secure, "estop": env.estop.is_set(),
            "paused": self.paused.is_set(), "boards": dict(env.health),
            "dropped_frames": env.drivers.drops.snapshot(),
            "lag": env.lag.report(env.clock.scale),
            "problem": self._problem(),
            "bus": None if self.link is None else self.link.report(),
            "tables_loaded": self._tables_loaded(),
            "model": self._model_status(),
        }
        with self._lock:
            self._status = status
        self.notifier.status(self._status_line())

    def _plan_in_use(self) -> str:
        """model-based's plan as the journal gave it back, for the start line."""
        if self.planner is None:
            return ""
        last, policy = self.store.last_plan, self.agent.policy
        if not isinstance(policy, ModelBasedPolicy) or not policy.plan.index or last is None:
            return ", no plan yet"
        if last.get("kind") == "load":
            return f", plan loaded at update {last['at']} ({last['file']})"
        return f", plan {last['version']} (swapped in at update {last['at']})"

    def _tables_loaded(self) -> dict[str, Any] | None:
        """The last tables loaded (``console load`` or ``initial_tables``), over restarts."""
        last = self.store.last_load
        return None if last is None else {"file": last["source"], "kept_as": last["file"], "at": last["at"]}

    def _model_status(self) -> dict[str, Any] | None:
        """model-based's side of the status: the plan in use (swapped in or loaded) and when
        it came, whether one is being made, and each estimated number with its interval."""
        if self.planner is None:
            return None
        last = self.store.last_plan
        plan = None
        if last is not None:
            plan = {k: last.get(k) for k in ("version", "at", "robot_s", "made_from", "seconds")}
            plan["loaded_from"] = last.get("source")            # a load's, None for a plan made
        return {"plan": plan, "planning": self.planner.busy, "problem": self.planner.failure,
                "estimates": self.planner.estimates or (last or {}).get("estimates", [])}

    def _state(self) -> str:
        """running; estop; disk full (or state not writable), bus down, waiting for boards —
        holds the service keeps by itself; pausing until the running skill has ended, then
        paused. Never running while a board is not ready."""
        if self.env is not None and self.env.estop.is_set():
            return "estop"
        if self._hold:
            return self._hold
        if self.paused.is_set():
            return "paused" if self._holding else "pausing"
        if self.env is not None and any(h != READY for h in self.env.health.values()):
            return "waiting for boards"
        return "running"

    def _problem(self) -> str | None:
        """What keeps the service from running, in words (None when nothing does)."""
        if self._write_error is not None:
            return str(self._write_error)
        if self._plan_error is not None:
            return f"plan not written: {self._plan_error}"
        if self.link is not None and self.link.state != UP:
            return f"bus down: {self.link.last_error} (tries {self.link.attempts})"
        if self.env is not None:
            waiting = [f"{b} {h}" for b, h in self.env.health.items() if h != READY]
            if waiting:
                return "boards not ready: " + ", ".join(waiting)
        return None

    def _status_line(self) -> str:
        st = self._status
        skill = (st.get("skill") or {}).get("action", "-")
        line = (f"{st.get('phase', '?')}: dominant {st.get('dominant', '?')}, skill {skill}, "
                f"Wb {st.get('wellbeing', float('nan')):.2f}, {st.get('updates', 0)} updates")
        return f"{st['state']}: {st['problem']}; {line}" if st.get("problem") else line

    # -- control socket (its own threads) ---------------------------------------------------
    def _handle_request(self, req: dict[str, Any]) -> dict[str, Any]:
        cmd = req["cmd"]
        if cmd == "status":
            with self._lock:
                return {"status": dict(self._status)}
        if cmd == "pause":
            self.paused.set()
            return {"paused": True}
        if cmd == "resume":
            self.paused.clear()
            return {"paused": False}
        if cmd == "estop":
            self._engage_estop()
            return {"estop": True}
        if cmd == "release":
            self._robot().release_estop()
            self._estop_early.clear()
            return {"estop": False}
        if cmd == "qtable":
            return {"qtable": qtable_dump(self.agent)}
        if cmd == "dashboard":
            if self.dashboard is None:
                raise ConfigError(self._dashboard_error or "the dashboard is off: a [maggied.dashboard] "
                                  "table in the configuration turns it on")
            tokens = self.dashboard.tokens
            return {"dashboard": {"url": self.dashboard.url, "operator": tokens.operator,
                                  "viewer": tokens.viewer}}
        if cmd == "phase":
            phase = req.get("phase")
            if phase not in ("explore", "exploit"):
                raise ConfigError(f'"phase" must be "explore" or "exploit", got {phase!r}')
            return self._ask_loop("phase", phase)
        if cmd == "save":
            return self._ask_loop("save", None)
        if cmd == "load":
            path = req.get("path")
            if not isinstance(path, str) or not path:
                raise ConfigError(f'"path" must name a tables file, got {path!r}')
            # the file the console opened and passed, if it did: the service reads what the
            # operator can, wherever it is (ProtectHome, PrivateTmp hide ~ and /tmp from it)
            fd = os.dup(req["fd"]) if isinstance(req.get("fd"), int) else None
            return self._ask_loop("load", (Path(path), fd))
        raise ConfigError(f"unknown command {cmd!r}")

    def _engage_estop(self) -> None:
        """The e-stop, from either socket's thread: at once on the robot, or — before the
        robot is up — as soon as it is."""
        self._estop_early.set()
        env = self.env
        if env is not None:
            env.engage_estop()

    def _ask_loop(self, name: str, arg: Any) -> dict[str, Any]:
        done, reply = threading.Event(), dict[str, Any]()
        with self._lock:
            self._requests.append((name, arg, done, reply))
        if not done.wait(10.0):
            raise MaggieError(f"the decision loop did not take the {name} request in time")
        if "error" in reply:
            raise MaggieError(reply["error"])
        return reply


def prepare_state_dir(state_dir: Path) -> None:
    """The state directory exists and is a directory, or a StateAccessError says why not."""
    try:
        state_dir.mkdir(parents=True, exist_ok=True)
    except FileExistsError:
        raise StateAccessError(f"{state_dir}: exists and is not a directory (the state "
                               "directory must be one)") from None
    except OSError as exc:
        raise StateAccessError(f"{state_dir}: cannot make the state directory: {exc.strerror}",
                               disk_full=exc.errno in FULL) from None
    if not state_dir.is_dir():
        raise StateAccessError(f"{state_dir}: is not a directory (the state directory must be one)")


def qtable_dump(agent: Agent) -> dict[str, Any]:
    """Q-values of every feasible (inner, object state, action), by name."""
    tables = agent.policy.tables
    s = agent.scenario
    if not isinstance(tables, ObjectQTables):
        return {"kind": getattr(tables, "kind", None), "note": "only object tables are dumped by name"}
    out: dict[str, Any] = {}
    for oi, obj in enumerate(s.objects):
        per_inner = {}
        for ii, inner in enumerate(s.inner_states):
            per_state = {}
            for si, state in enumerate(obj.states):
                per_state[state] = {s.actions[obj.actions[a]].name: float(tables.tables[oi][ii, si, a])
                                    for a in agent.layout.local_feasible[oi][si]}
            per_inner[inner] = per_state
        out[obj.name] = per_inner
    return out


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="maggied",
        description="Maggie's decision service: runs perceive -> select -> skill -> learn forever, "
                    "keeping every completed learning update on disk. Under systemd it notifies "
                    "READY, WATCHDOG and STATUS. SIGTERM stops it cleanly.")
    p.add_argument("--config", help="TOML configuration (see maggie_hw/service/config.py; "
                                    "default /etc/maggie/maggied.toml if it exists)")
    p.add_argument("--hardware", choices=("can", "sim"),
                   help="sim: emulated boards in this process; can: the configured bus")
    p.add_argument("--state-dir", help="journal, snapshot and decision log directory")
    p.add_argument("--socket", help="control socket path")
    p.add_argument("--time-scale", type=float,
                   help="robot seconds per wall second (sim only; > 0, at most 100000)")
    p.add_argument("--fresh", action="store_true",
                   help="start learning from scratch: the existing state files are renamed aside")
    p.add_argument("--hours", type=float,
                   help="stop after this many robot hours from now, on a fresh or a resumed state "
                        "(default: never)")
    p.add_argument("--print-updates", action="store_true",
                   help="print 'durable N' on stdout once update N is on disk")
    p.add_argument("--version", action="version", version=f"maggied {__version__}")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        path = args.config
        if path is None and Path("/etc/maggie/maggied.toml").exists():
            path = "/etc/maggie/maggied.toml"
        cfg = load_config(path)
        for key in ("hardware", "state_dir", "socket", "time_scale"):
            value = getattr(args, key)
            if value is not None:
                setattr(cfg, key, Path(value) if key in ("state_dir", "socket") else value)
        if args.time_scale is not None and (problem := time_scale_problem(args.time_scale)):
            raise ConfigError(f"--time-scale: {problem}")
        if args.hours is not None and not (args.hours > 0 and math.isfinite(args.hours)):
            raise ConfigError(f"--hours: expected a finite number > 0, got {args.hours!r}")
        if cfg.time_scale != 1.0 and cfg.hardware != "sim":
            raise ConfigError(f"{cfg.source}: time_scale {cfg.time_scale:g} needs the simulated "
                              "hardware; the real robot runs in real time")
        service = Service(cfg, fresh=args.fresh, hours=args.hours, print_updates=args.print_updates)

        def on_term(signum, frame):
            service.stop.set()
            if service.env is not None:
                service.env.request_cancel("service stopping")

        signal.signal(signal.SIGTERM, on_term)
        signal.signal(signal.SIGINT, on_term)
        return service.run()
    except StateFileError as exc:
        print(f"maggied: error: {exc}\nmaggied: nothing was overwritten; to start learning from "
              "scratch run with --fresh (the old files are kept aside)", file=sys.stderr)
        return EXIT_USAGE
    except HardwareUnavailable as exc:
        print(f"maggied: error: {exc} (exit {EXIT_TEMPFAIL}: worth trying again)", file=sys.stderr)
        return EXIT_TEMPFAIL
    except StateAccessError as exc:
        if not exc.disk_full:
            print(f"maggied: error: {exc}", file=sys.stderr)
            return EXIT_USAGE
        print(f"maggied: error: {exc} (exit {EXIT_TEMPFAIL}: the disk is full; worth trying again "
              "once space is freed)", file=sys.stderr)
        return EXIT_TEMPFAIL
    except MaggieError as exc:
        print(f"maggied: error: {exc}", file=sys.stderr)
        return EXIT_USAGE


if __name__ == "__main__":
    sys.exit(main())
