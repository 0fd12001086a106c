"""model-based on the service: its planner in a process of its own, each plan it makes
journaled and then swapped in between two skills.

A plan that cannot be written (a full disk) is tried again every ``RETRY_WALL_S``; while the
robot has a plan it goes on with it, and with none at all yet (a fresh state) no skill
starts (``holds``). The planner is imported only here, and only for ``model-based``: its
numerics are half a second of every start.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np

from maggie_hw.decision.model_based import ModelBasedPolicy, empty_plan
from maggie_hw.decision.policies import Policy
from maggie_hw.errors import StateWriteError
from maggie_hw.scenario.model import Scenario
from maggie_hw.service.core.pending import RETRY_WALL_S  # a plan is a state write too
from maggie_hw.service.state.learning_store import LearningStore

if TYPE_CHECKING:
    from maggie_hw.planning.background import BackgroundPlanner, PlanReady

logger = logging.getLogger(__name__)

def has_plan(policy: Policy) -> bool:
    """Not model-based, or model-based with a plan in use (not the empty one of a start)."""
    return not isinstance(policy, ModelBasedPolicy) or bool(policy.plan.index)


class PlanSwaps:
    """The planning process of one service, and the plans it made waiting to go in."""

    def __init__(self, prior: Scenario, seed: int) -> None:
        from maggie_hw.planning.background import BackgroundPlanner
        self.prior = prior
        self.planner: BackgroundPlanner = BackgroundPlanner(prior, np.random.SeedSequence([seed, 7]))
        self.ready: PlanReady | None = None         # a plan made, waiting to be swapped in
        self.error: StateWriteError | None = None   # the plan made could not be written
        self._retry_at = 0.0
        self._said: str | None = None               # the planner's failure last told
        self.on_swap: Callable[[dict[str, Any]], None] | None = None   # told each plan's journal line

    def policy(self) -> ModelBasedPolicy:
        """The policy, with no plan until the journal (or the first plan made) gives it one."""
        return ModelBasedPolicy(self.prior, self.planner, np.random.default_rng(0),
                                plan=empty_plan(len(self.planner.planned_actions)))

    def start(self, policy: ModelBasedPolicy, store: LearningStore, wait: Callable[[], None],
              stop: Callable[[], bool]) -> None:
        """Hand the planning process what the robot has lived through; with no plan yet (a
        fresh state), wait for the first with ``wait`` (the bus and the watchdog pumped)."""
        if policy.plan.index:
            self.planner.plan(policy.plan)
            return
        logger.info("model-based: making the first plan, from the scenario's numbers"
              + (f" and {policy.records} skills lived" if policy.records else ""))
        self.ready = self.planner.first_plan(wait, stop)
        self.swap(policy, store)

    def swap(self, policy: ModelBasedPolicy, store: LearningStore) -> None:
        """Between two skills: a plan the planning process made goes in, journaled first."""
        planner = self.planner
        if self.ready is None:
            self.ready = planner.poll()
        if planner.failure and planner.failure != self._said:
            logger.warning(f"model-based: {planner.failure}; the robot goes on with its plan")
        self._said = planner.failure
        ready = self.ready
        if ready is None or time.monotonic() < self._retry_at:
            return
        try:
            entry = store.swap_plan(ready.plan, ready.made_from, ready.seconds, ready.estimates)
        except StateWriteError as exc:
            # tried again between two skills; with no plan at all yet, no skill starts meanwhile
            if self.error is None:
                logger.warning(f"model-based: plan not written: {exc}; "
                    + ("holding: no skill starts until it is" if not has_plan(policy)
                       else "the robot goes on with its plan") + f" (tried every {RETRY_WALL_S:g} s)")
            self.error, self._retry_at = exc, time.monotonic() + RETRY_WALL_S
            return
        if self.error is not None:
            logger.warning("model-based: the plan is written again; resuming")
        self.error = None
        self.ready = None
        logger.info(f"plan {entry['version']} swapped in at update {entry['at']} (made from "
                    f"{ready.made_from} skills in {ready.seconds:.1f} s)")
        if self.on_swap is not None:
            self.on_swap(entry)

    def in_use(self, policy: Policy, store: LearningStore) -> str:
        """The plan as the journal gave it back, for the start line."""
        last = store.last_plan
        if not has_plan(policy) or last is None:
            return ", no plan yet"
        if last.get("kind") == "load":
            return f", plan loaded at update {last['at']} ({last['file']})"
        return f", plan {last['version']} (swapped in at update {last['at']})"

    def status(self, store: LearningStore) -> dict[str, Any]:
        """The status's ``model``: the plan in use (swapped in or loaded) and when it came,
        whether one is being made, and each estimated number with its interval."""
        last = store.last_plan
        plan = None
        if last is not None:
            plan = {k: last.get(k) for k in ("version", "at", "robot_s", "made_from", "seconds")}
            plan["loaded_from"] = last.get("source")            # a load's, None for a plan made
        return {"plan": plan, "planning": self.planner.busy, "problem": self.planner.failure,
                "estimates": self.planner.estimates or (last or {}).get("estimates", [])}

    def close(self) -> None:
        self.planner.close()
