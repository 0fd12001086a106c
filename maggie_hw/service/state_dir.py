"""The service's state directory opened: locked for this service alone, the journal replayed
into the learner, the decision log beside it, and a fresh state started from the configured
initial tables.

A ``--fresh`` start sets the old files aside, never deletes them; a decision-log row whose
update a crash kept from the journal is marked so, never dropped.
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from maggie_hw.decision.agent import Agent
from maggie_hw.decision.model_based import ModelBasedPolicy
from maggie_hw.decision.policies import Policy
from maggie_hw.errors import ConfigError, StateAccessError, StateFileError
from maggie_hw.scenario.model import Scenario
from maggie_hw.service.config import ServiceConfig
from maggie_hw.service.decision_log import DecisionLog
from maggie_hw.service.journal import LearningStore
from maggie_hw.service.lock import StateLock
from maggie_hw.service.retention import rotated_logs
from maggie_hw.service.robot_time import RobotTimeMark
from maggie_hw.service.state_files import DECISION_LOG, run_files, set_aside
from maggie_hw.storage import FULL


@dataclass
class OpenState:
    lock: StateLock
    agent: Agent
    store: LearningStore
    log: DecisionLog
    robot_s: float = 0.0        # where the robot's time goes on from: the last life's end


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


def continues(state_dir: Path) -> tuple[int, float] | None:
    """Where a decision log begun anew goes on from: the last rotated log's last step (a kill
    came between a rotation and the log begun again), if there is one."""
    rotated = rotated_logs(state_dir)
    if (state_dir / DECISION_LOG).exists() or not rotated:
        return None
    last = DecisionLog(rotated[-1][1], create=False)
    try:
        return last.next_id - 1, last.end_s()
    finally:
        last.close()


def lock_state(cfg: ServiceConfig) -> StateLock:
    """The state directory, made if missing, locked for this service alone: the first thing a
    service does, before it reads its e-stop latch or serves a socket."""
    state_dir = Path(cfg.state_dir)
    prepare_state_dir(state_dir)
    lock = StateLock(state_dir)
    lock.acquire()
    return lock


def open_state(cfg: ServiceConfig, lock: StateLock, prior: Scenario, policy: str | Policy, fresh: bool,
               print_updates: bool) -> OpenState:
    """The state of ``cfg.state_dir``, which ``lock`` holds (released again if opening it
    fails)."""
    state_dir = Path(cfg.state_dir)
    try:
        agent, store, log = _open_locked(cfg, state_dir, prior, policy, fresh, print_updates)
        # the journal's last word, the decision log's last step where a kill came after it,
        # or how far robot time was said while the robot was held
        robot_s = max(store.progress.robot_s, log.end_s(), RobotTimeMark(state_dir).read())
        return OpenState(lock, agent, store, log, robot_s)
    except BaseException:
        lock.release()           # (a process ends anyway; a caller in-process not)
        raise


def _open_locked(cfg: ServiceConfig, state_dir: Path, prior: Scenario, policy: str | Policy,
                 fresh: bool, print_updates: bool) -> tuple[Agent, LearningStore, DecisionLog]:
    probe = Agent(prior, policy, np.random.default_rng(0))
    store = LearningStore(state_dir, probe, cfg.snapshot_every, cfg.retention.segment_bytes)
    if print_updates:
        store.on_durable = lambda index: print(f"durable {index}", flush=True)
    if fresh and run_files(state_dir):
        try:
            moved = set_aside(state_dir, time.strftime("%Y%m%dT%H%M%S"))
        except OSError as exc:
            raise StateAccessError(f"{state_dir}: cannot set the old state aside: "
                                   f"{exc.strerror}") from None
        print("maggied: --fresh: previous state kept as " + ", ".join(map(str, moved)), flush=True)
    progress = store.open()
    if cfg.initial_tables is not None:
        if progress.updates or store.loads:
            print(f"maggied: resuming at update {progress.updates}; initial_tables "
                  f"({cfg.initial_tables}) starts a fresh state only", file=sys.stderr)
        else:
            try:
                data, scratch = store.check_load(cfg.initial_tables)
            except StateFileError as exc:        # the configuration names a file that cannot be
                raise ConfigError(f"{cfg.source}: initial_tables: {exc}") from None
            name = store.load(data, scratch, str(cfg.initial_tables))
            print(f"maggied: started from {cfg.initial_tables} (kept as {state_dir / name})",
                  flush=True)
    # A fresh random stream per life of the service, reproducible from seed and progress.
    probe.rng = np.random.default_rng([cfg.seed, progress.updates])
    if isinstance(probe.policy, ModelBasedPolicy):
        probe.policy.rng = np.random.default_rng([cfg.seed, progress.updates, 1])
    log = DecisionLog(state_dir / DECISION_LOG, prior.name, policy=probe.policy.name,
                      continues=continues(state_dir))
    lost = log.forget_updates_from(progress.updates)
    if lost:
        print(f"maggied: {log.path}: {lost} step(s) whose update a crash kept from the journal "
              "are marked so", file=sys.stderr)
    return probe, store, log
