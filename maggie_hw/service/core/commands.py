"""The operator's requests, from the control socket's threads (the console's lines, and the
dashboard's from the doors process): answered at once where a flag or a copy will do — the
status, pause, resume, the e-stop, the Q-values — or handed to the decision loop, which alone
touches the learning state and carries them out between two pumps (phase, save, load) while
the asking thread waits for its reply.

Who asks is in every request: the kernel's word (``peer``: the program, pid and uid on the
socket's other end) and the caller's (``by``, the dashboard's page and its address), which
the e-stop's latch and the decision log's acts keep. A request ``"as": "viewer"`` (the
dashboard's viewer) may only watch. Before the robot is up — the journal being opened, the
boards awaited — the status, the e-stop and its release, pause and resume are answered
(the e-stop first of all); the rest wait for it.
"""

from __future__ import annotations

import logging
import os
import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

from maggie_hw.decision.agent import Agent
from maggie_hw.decision.qtables import ObjectQTables
from maggie_hw.errors import ConfigError, MaggieError
from maggie_hw.service.state.learning_store import LearningStore

logger = logging.getLogger(__name__)

LOOP_WAIT_S = 10.0          # wall seconds a request waits for the loop to take it


@dataclass
class LoopRequest:
    name: str
    arg: Any
    by: str = ""                        # who asked (``who``), for the acts the log keeps
    done: threading.Event = field(default_factory=threading.Event)
    reply: dict[str, Any] = field(default_factory=dict)


class LoopRequests:
    """Requests waiting for the decision loop, and their replies."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._waiting: list[LoopRequest] = []

    def ask(self, name: str, arg: Any, by: str = "") -> dict[str, Any]:
        """From a socket's thread: the loop's reply, or a MaggieError (its error, or none in time)."""
        request = LoopRequest(name, arg, by)
        with self._lock:
            self._waiting.append(request)
        if not request.done.wait(LOOP_WAIT_S):
            raise MaggieError(f"the decision loop did not take the {name} request in time")
        if "error" in request.reply:
            raise MaggieError(request.reply["error"])
        return request.reply

    def take(self) -> list[LoopRequest]:
        """From the loop: every request waiting (each answered with ``done.set()`` once done)."""
        with self._lock:
            taken, self._waiting = self._waiting, []
        return taken


def carry_out(request: LoopRequest, agent: Agent, store: LearningStore) -> None:
    """In the loop: one request done, its reply (or its error) in ``request.reply``."""
    reply = request.reply
    try:
        if request.name == "phase":
            agent.set_phase(request.arg)
            store.snapshot(phase=request.arg)
            reply["phase"] = request.arg
        elif request.name == "save":
            store.snapshot()
            reply["saved"] = str(store.snapshot_path)
            reply["updates"] = store.progress.updates
        elif request.name == "load":
            # checked whole first; then copied, journaled and only then applied
            source, fd = request.arg
            try:
                data, scratch = store.check_load(source, fd)
            finally:
                if fd is not None:
                    os.close(fd)
            kept = store.load(data, scratch, str(source))
            logger.info(f"tables loaded from {source} at update {store.progress.updates} "
                        f"(kept as {kept})")
            reply.update(tables_loaded(store) or {})
    except MaggieError as exc:
        reply["error"] = str(exc)


def tables_loaded(store: LearningStore) -> dict[str, Any] | None:
    """The last tables loaded (``console load`` or ``initial_tables``), over restarts."""
    last = store.last_load
    return None if last is None else {"file": last["source"], "kept_as": last["file"], "at": last["at"]}


class DashboardTokens(Protocol):
    """The dashboard's two tokens, as the dashboard-url request hands them out."""

    @property
    def operator(self) -> str: ...
    @property
    def viewer(self) -> str: ...


class Operated(Protocol):
    """What of the service a request reaches."""

    agent: Agent
    paused: threading.Event
    loop_requests: LoopRequests

    @property
    def ready(self) -> bool: ...
    @property
    def tokens(self) -> DashboardTokens | None: ...
    def status_now(self) -> dict[str, Any]: ...
    def door(self, name: str) -> dict[str, Any] | None: ...
    def engage_estop(self, by: str) -> dict[str, Any]: ...
    def release_estop(self, by: str) -> None: ...
    def pause(self, by: str, on: bool) -> None: ...


ROLES = ("operator", "viewer")


@dataclass(frozen=True)
class Command:
    """One of the operator's commands, and who may give it when: the one table the control
    socket, the dashboard and the console all take their command set from."""

    name: str
    watching: bool = False          # a viewer may ask it (it changes nothing)
    before_ready: bool = False      # answered while the robot is still starting
    on_dashboard: bool = False      # a button of the dashboard (POST /api/<name>)


COMMANDS: dict[str, Command] = {c.name: c for c in (
    Command("status", watching=True, before_ready=True),
    Command("pause", before_ready=True, on_dashboard=True),
    Command("resume", before_ready=True, on_dashboard=True),
    Command("phase", on_dashboard=True),
    Command("estop", before_ready=True, on_dashboard=True),
    Command("release", before_ready=True, on_dashboard=True),
    Command("qtable", watching=True),
    Command("save", on_dashboard=True),
    Command("load"),
    Command("dashboard"),
)}
WATCHING = tuple(c.name for c in COMMANDS.values() if c.watching)            # what a viewer may ask
BEFORE_READY = tuple(c.name for c in COMMANDS.values() if c.before_ready)
DASHBOARD_COMMANDS = tuple(c.name for c in COMMANDS.values() if c.on_dashboard)


def who(req: dict[str, Any]) -> str:
    """Who asked, in words: the caller's own (``by``) and the kernel's (``peer``)."""
    said, peer = req.get("by"), str(req.get("peer") or "a caller")
    return f"{said[:120]} (via {peer})" if isinstance(said, str) and said else peer


def dispatch(service: Operated, req: dict[str, Any]) -> dict[str, Any]:
    """One request's reply (``ControlServer`` has checked it is an object with a ``cmd``);
    a ConfigError or MaggieError is the reply's error."""
    cmd, role = req["cmd"], req.get("as", "operator")
    if role not in ROLES:
        raise ConfigError(f'"as" must be "operator" or "viewer", got {role!r}')
    if role == "viewer" and cmd not in WATCHING:
        raise ConfigError(f"a viewer may watch ({', '.join(WATCHING)}), not {cmd}")
    if not service.ready and cmd not in BEFORE_READY:
        raise MaggieError(f"the robot is still starting: {cmd} is answered once it is up "
                          "(`maggie console status` says when)")
    if cmd == "status":
        return {"status": service.status_now()}
    if cmd in ("pause", "resume"):
        service.pause(who(req), cmd == "pause")
        return {"paused": cmd == "pause"}
    if cmd == "estop":
        return {"estop": True, **service.engage_estop(who(req))}
    if cmd == "release":
        service.release_estop(who(req))
        return {"estop": False}
    if cmd == "qtable":
        return {"qtable": qtable_dump(service.agent)}
    if cmd == "dashboard":
        door, tokens = service.door("dashboard"), service.tokens
        if door is None or tokens is None:
            raise ConfigError("the dashboard is off: a [maggied.dashboard] table in the configuration "
                              "turns it on")
        if door.get("error") or not door.get("url"):
            raise ConfigError(door.get("error") or "the dashboard is not listening now")
        return {"dashboard": {"url": door["url"], "operator": tokens.operator, "viewer": tokens.viewer}}
    if cmd == "phase":
        phase = req.get("phase")
        if phase not in ("explore", "exploit"):
            raise ConfigError(f'"phase" must be "explore" or "exploit", got {phase!r}')
        return service.loop_requests.ask("phase", phase, who(req))
    if cmd == "save":
        return service.loop_requests.ask("save", None)
    if cmd == "load":
        path = req.get("path")
        if not isinstance(path, str) or not path:
            raise ConfigError(f'"path" must name a tables file, got {path!r}')
        # the file the console opened and passed, if it did: the service reads what the
        # operator can, wherever it is (ProtectHome, PrivateTmp hide ~ and /tmp from it)
        fd = os.dup(req["fd"]) if isinstance(req.get("fd"), int) else None
        return service.loop_requests.ask("load", (Path(path), fd))
    raise ConfigError(f"unknown command {cmd!r}")


def qtable_dump(agent: Agent) -> dict[str, Any]:
    """Q-values of every feasible (inner, object state, action), by name."""
    tables = agent.policy.tables
    s = agent.scenario
    if tables is None:
        raise ConfigError(f"policy {agent.policy.name} plans, it learns no Q-tables: `maggie console "
                          "status` shows its plan and the numbers it estimates")
    if not isinstance(tables, ObjectQTables):
        raise ConfigError(f"policy {agent.policy.name} learns one table over whole perceived states, "
                          "not one per object: it has no Q-values per object to show")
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
