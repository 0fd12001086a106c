"""What a service's policy has learned, as the journal keeps it: Q-tables, or a plan and experience.

The journal (:mod:`maggie_hw.service.state.learning_store`) is the same for every policy — a header, one
line per learning step, loads, snapshots covering a prefix — and it asks one of these how to
save, check, replay and replace what the policy holds:

- :class:`LearnedTables` for the paper's learners: a snapshot is the Q-tables; a step's line is
  replayed through the policy's own update and must give the logged values bit for bit.
- :class:`LearnedPlan` for ``model-based``: a snapshot is the plan in use; a step's line carries
  the experience record (what the estimator is fitted to), so a restart remembers every skill
  the robot lived through; and a plan the planning process made is a line of its own, swapped
  in between two skills, its file kept beside the journal — a restart puts the same plan in
  at the same step.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from maggie_hw.decision.agent import Agent
from maggie_hw.decision.model_based import (
    PLAN_KIND,
    ModelBasedPolicy,
    Plan,
    empty_plan,
    load_plan,
    plan_arrays,
    plan_of,
)
from maggie_hw.decision.observation import Experience, experience_entry, experience_from
from maggie_hw.decision.qtables import (
    arrays_digest,
    file_header,
    load_tables,
    read_tables_file,
    save_tables,
    write_tables_file,
)
from maggie_hw.errors import StateFileError
from maggie_hw.service.state.layout import STATE_MODE


class LearnedTables:
    kind = "tables"
    recalled = True             # a snapshot holds all that the steps it covers taught

    def __init__(self, agent: Agent) -> None:
        if agent.policy.tables is None:
            raise StateFileError(f"the {agent.policy.name} policy learns nothing; there is no state to keep")
        self.agent = agent
        self.tables = agent.policy.tables

    def reset(self, plan_only: bool = False) -> None:
        self.tables.fill(self.agent.personality.initial_q)

    def load_snapshot(self, path: Path) -> dict[str, Any]:
        return load_tables(self.tables, path)

    def save_snapshot(self, path: Path, extra: dict[str, Any]) -> None:
        save_tables(self.tables, path, extra=extra, mode=STATE_MODE)

    def digest(self, bound_to: str) -> str:
        """Of the tables held now, bound to a journal digest (the snapshot's binding)."""
        return arrays_digest(self.tables.arrays(), bound_to)

    def step_extra(self, index: int) -> dict[str, Any]:
        return {}

    def covered(self, entry: dict[str, Any]) -> None:
        """A step the snapshot already holds: nothing to do, the tables have it."""

    def replay(self, entry: dict[str, Any], journal: Path) -> None:
        agent = self.agent
        e = entry
        before, after = agent.policy.learn(e["action"], e["inner"], tuple(e["states"]), e["reward"],
                                           e["inner_next"], tuple(e["states_next"]), e["alpha"],
                                           agent.personality.gamma)
        if before != e["q_before"] or after != e["q_after"]:
            raise StateFileError(f"{journal}: replaying update {e['index']} gives "
                                 f"{before!r} -> {after!r}, the journal says "
                                 f"{e['q_before']!r} -> {e['q_after']!r}: journal and snapshot disagree")

    def check(self, path: Path, data: bytes) -> Any:
        """The tables of a file of ``maggie train`` (this structure) whose bytes are ``data``,
        applying nothing."""
        scratch = type(self.tables)(self.tables.layout, self.agent.personality.initial_q)
        load_tables(scratch, path, numbers_may_differ=True, data=data)
        return scratch

    def apply(self, checked: Any) -> None:
        self.tables.set_arrays(checked.arrays())


class LearnedPlan:
    kind = "plan"

    def __init__(self, agent: Agent) -> None:
        policy = agent.policy
        assert isinstance(policy, ModelBasedPolicy)
        self.agent = agent
        self.policy = policy
        self.scenario = agent.scenario
        self.actions = policy.planner.planned_actions
        self._blank = policy.memory()           # what a policy that lived nothing remembers
        self.recalled = False                   # the snapshot gave back what the journal's steps showed

    def reset(self, plan_only: bool = False) -> None:
        """No plan and — unless ``plan_only`` — nothing remembered: the service makes a plan
        from the experience the journal gives back."""
        self.apply(empty_plan(len(self.actions)))
        if not plan_only:
            self.policy.recall(self._blank)
            self.recalled = False

    def load_snapshot(self, path: Path) -> dict[str, Any]:
        """The plan in use and — in a snapshot that keeps it — what the policy remembers of
        every step it covers (its counts, the estimator's samples): a restart then replays
        only the journal's steps after it."""
        header, arrays = read_tables_file(path, PLAN_KIND, self.scenario, numbers_may_differ=True)
        plan = plan_of(self.scenario, self.actions, path, arrays)
        memory = None
        if "memory" in arrays:
            try:
                memory = json.loads(arrays["memory"].tobytes().decode())
            except (ValueError, UnicodeDecodeError) as exc:
                raise StateFileError(f"{path}: what the policy remembers does not read ({exc})") from None
        plan.version = int(header.get("plan_version", 0))
        self.apply(plan)
        if memory is not None:
            try:
                self.policy.recall(memory)
            except (KeyError, TypeError, ValueError) as exc:
                self.reset()
                raise StateFileError(f"{path}: what the policy remembers is not of this scenario "
                                     f"({type(exc).__name__}: {exc})") from None
        self.recalled = memory is not None
        return header

    def _arrays(self) -> dict[str, np.ndarray]:
        memory = json.dumps(self.policy.memory(), separators=(",", ":")).encode()
        return {**plan_arrays(self.policy.plan, self.scenario, self.actions),
                "memory": np.frombuffer(memory, dtype=np.uint8)}

    def save_snapshot(self, path: Path, extra: dict[str, Any]) -> None:
        header = file_header(self.scenario, PLAN_KIND, {"plan_version": self.policy.plan.version, **extra})
        write_tables_file(path, header, self._arrays(), mode=STATE_MODE)

    def digest(self, bound_to: str) -> str:
        """Of the plan in use and what the policy remembers, bound to a journal digest (the
        snapshot's binding)."""
        return arrays_digest(self._arrays(), bound_to)

    def step_extra(self, index: int) -> dict[str, Any]:
        """The experience record of update ``index`` (one per update, in order: the latest)."""
        last = self.policy.last
        assert last is not None and self.policy.records == index + 1, (self.policy.records, index)
        return {"experience": experience_entry(last)}

    def covered(self, entry: dict[str, Any]) -> None:
        """A step the snapshot holds the plan after: what it showed is remembered (already, if
        the snapshot kept it)."""
        if not self.recalled:
            self.policy.remember(self._record(entry))

    def replay(self, entry: dict[str, Any], journal: Path) -> None:
        self.policy.remember(self._record(entry))

    def _record(self, entry: dict[str, Any]) -> Experience:
        try:
            return experience_from(entry["experience"])
        except (KeyError, TypeError, ValueError) as exc:
            raise StateFileError(f"update {entry.get('index')!r} has no experience record "
                                 f"({exc}): not a model-based journal line") from None

    def check(self, path: Path, data: bytes) -> Plan:
        plan, header = load_plan(self.scenario, self.actions, path, data)
        plan.version = int(header.get("plan_version", 0))
        return plan

    def apply(self, checked: Plan) -> None:
        self.policy.plan = checked
        adopt = getattr(self.policy.planner, "adopt", None)
        if adopt is not None:
            adopt(checked)


def learned_of(agent: Agent) -> LearnedTables | LearnedPlan:
    return LearnedPlan(agent) if isinstance(agent.policy, ModelBasedPolicy) else LearnedTables(agent)
