"""The service's state directory opened: locked for this service alone, the journal replayed
into the learner, the decision log beside it, and a fresh state started from the configured
initial tables.

A ``--fresh`` start sets the old files aside, never deletes them; a decision-log row whose
update a crash kept from the journal is marked so, never dropped.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from maggie_hw.decision.agent import Agent
from maggie_hw.decision.model_based import ModelBasedPolicy
from maggie_hw.decision.policies import Policy
from maggie_hw.errors import ConfigError, StateAccessError, StateFileError
from maggie_hw.scenario.model import Scenario
from maggie_hw.service.config import ServiceConfig
from maggie_hw.service.state.decision_log import DecisionLog
from maggie_hw.service.state.layout import DECISION_LOG, JOURNAL, numbered, run_files, set_aside
from maggie_hw.service.state.learning_store import LearningStore
from maggie_hw.service.state.lock import StateLock
from maggie_hw.service.state.retention import rotated_logs
from maggie_hw.service.state.robot_time import RobotTimeMark
from maggie_hw.storage import FULL, passes

logger = logging.getLogger(__name__)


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
                               disk_full=exc.errno in FULL, temporary=passes(exc, state_dir)) from None
    if not state_dir.is_dir():
        raise StateAccessError(f"{state_dir}: is not a directory (the state directory must be one)")


def refuse_an_orphan_log(state_dir: Path) -> None:
    """No journal, beside the decision log of a run that lived (a log is only ever made
    after its journal): the journal was lost. The new run wrote into the old log; it is
    refused, nothing touched — not even opened, which would leave SQLite's files beside it."""
    log, rotated = state_dir / DECISION_LOG, rotated_logs(state_dir)
    if (state_dir / JOURNAL).exists() or not (log.exists() or rotated):
        return
    if numbered(state_dir, "journal") or numbered(state_dir, "base"):
        return                  # the journal's segments are there: the store says what is lost
    what = f"{log}: the decision log of a run that lived" if log.exists() else \
        f"{rotated[-1][1]}: the decision log's rotated pieces of a run that lived"
    raise StateFileError(f"{what}, and no journal ({state_dir / JOURNAL}): the journal was lost; "
                         "nothing is started over beside its log")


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
               on_durable: Callable[[int], None] | None = None) -> OpenState:
    """The state of ``cfg.state_dir``, which ``lock`` holds (released again if opening it
    fails)."""
    state_dir = Path(cfg.state_dir)
    try:
        agent, store, log = _open_locked(cfg, state_dir, prior, policy, fresh, on_durable)
        # the journal's last word, the decision log's last step where a kill came after it,
        # or how far robot time was said while the robot was held
        robot_s = max(store.progress.robot_s, log.end_s(), RobotTimeMark(state_dir).read())
        return OpenState(lock, agent, store, log, robot_s)
    except BaseException:
        lock.release()           # (a process ends anyway; a caller in-process not)
        raise


def _open_locked(cfg: ServiceConfig, state_dir: Path, prior: Scenario, policy: str | Policy,
                 fresh: bool, on_durable: Callable[[int], None] | None
                 ) -> tuple[Agent, LearningStore, DecisionLog]:
    probe = Agent(prior, policy, np.random.default_rng(0))
    store = LearningStore(state_dir, probe, cfg.snapshot_every, cfg.retention.segment_bytes)
    if on_durable is not None:
        store.on_durable = on_durable
    if fresh and run_files(state_dir):
        try:
            moved = set_aside(state_dir, time.strftime("%Y%m%dT%H%M%S"))
        except OSError as exc:
            raise StateAccessError(f"{state_dir}: cannot set the old state aside: "
                                   f"{exc.strerror}") from None
        logger.info("--fresh: previous state kept as " + ", ".join(map(str, moved)))
    refuse_an_orphan_log(state_dir)
    progress = store.open()
    if cfg.initial_tables is not None:
        if progress.updates or store.loads:
            logger.warning(f"resuming at update {progress.updates}; initial_tables "
                           f"({cfg.initial_tables}) starts a fresh state only")
        else:
            try:
                data, scratch = store.check_load(cfg.initial_tables)
            except StateFileError as exc:        # the configuration names a file that cannot be
                raise ConfigError(f"{cfg.source}: initial_tables: {exc}") from None
            name = store.load(data, scratch, str(cfg.initial_tables))
            logger.info(f"started from {cfg.initial_tables} (kept as {state_dir / name})")
    # A fresh random stream per life of the service, reproducible from seed and progress.
    probe.rng = np.random.default_rng([cfg.seed, progress.updates])
    if isinstance(probe.policy, ModelBasedPolicy):
        probe.policy.rng = np.random.default_rng([cfg.seed, progress.updates, 1])
    log = DecisionLog(state_dir / DECISION_LOG, prior.name, policy=probe.policy.name,
                      continues=continues(state_dir), wal_bytes=cfg.retention.wal_bytes)
    say_what_the_log_lost(state_dir, log, progress.updates, store.journal_path, progress.steps)
    return probe, store, log


def say_what_the_log_lost(state_dir: Path, log: DecisionLog, updates: int, journal: Path,
                          steps: int = 0) -> None:
    """The decision log against the journal, said as what it is: a step whose update a crash
    kept from the journal (one: a row is written before its update's line), updates the
    journal lost (more than one), steps the log lost (its write-ahead log cut or deleted: the
    journal holds updates whose rows are not there), a log begun anew (deleted, replaced).
    Where the log's rows end before row ``steps``, which the journal says was written, its
    rows are numbered on from there: a row id never stands for two steps."""
    own = log.next_id - 1
    renumbered = log.number_on_from(steps)
    on = f"; its rows go on from {log.next_id}" if renumbered else ""
    lost = log.forget_updates_from(updates)
    if lost == 1:
        logger.warning(f"{log.path}: 1 step whose update a crash kept from the journal is marked so")
    elif lost:
        logger.warning(f"{journal}: {lost} updates the decision log holds are missing from the "
                       f"journal, which ends at update {updates}: lost (a crash loses one at most); their "
                       "steps are marked so")
    if not updates:
        return
    last = log.last_update()
    for _, piece in reversed(rotated_logs(state_dir) if last is None else []):
        older = DecisionLog(piece, create=False)
        try:
            last = older.last_update()
        finally:
            older.close()
        break
    if last is None and own == 0:
        logger.warning(f"{log.path}: begun anew while the journal holds {updates} updates: the "
                       f"decision log was deleted or replaced, the steps before are not in it{on}")
    elif last is not None and last < updates - 1:
        logger.warning(f"{log.path}: its steps end at update {last}, the journal's at {updates - 1}: "
                       f"the rows of {updates - 1 - last} learning steps are lost (its write-ahead log "
                       f"cut or deleted?){on}")
    elif renumbered:
        logger.warning(f"{log.path}: its rows end at {own}, the journal says row {steps} was "
                       f"written: {steps - own} rows are lost{on}")
