"""What a service's policy has learned, as the journal keeps it: Q-tables, or a plan and experience.

The journal (:mod:`maggie_hw.service.journal`) is the same for every policy — a header, one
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

from pathlib import Path
from typing import Any

from maggie_hw.decision.agent import Agent
from maggie_hw.decision.model_based import (
    ModelBasedPolicy,
    Plan,
    empty_plan,
    load_plan,
    plan_arrays,
    save_plan,
)
from maggie_hw.decision.observation import Experience, Observation
from maggie_hw.decision.qtables import arrays_digest, load_tables, save_tables
from maggie_hw.errors import StateFileError


class LearnedTables:
    kind = "tables"

    def __init__(self, agent: Agent) -> None:
        if agent.policy.tables is None:
            raise StateFileError(f"the {agent.policy.name} policy learns nothing; there is no state to keep")
        self.agent = agent
        self.tables = agent.policy.tables

    def reset(self) -> None:
        self.tables.fill(self.agent.personality.initial_q)

    def load_snapshot(self, path: Path) -> dict[str, Any]:
        return load_tables(self.tables, path)

    def save_snapshot(self, path: Path, extra: dict[str, Any]) -> None:
        save_tables(self.tables, path, extra=extra)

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


def _observation(o: Observation) -> dict[str, Any]:
    return {"states": list(o.states), "drives": list(o.drives), "time_s": o.time_s,
            "levels": list(o.levels)}


def _from(d: dict[str, Any]) -> Observation:
    return Observation(tuple(int(x) for x in d["states"]), tuple(float(x) for x in d["drives"]),
                       float(d["time_s"]), tuple(float(x) for x in d["levels"]))


def experience_entry(e: Experience) -> dict[str, Any]:
    """An experience record as a journal field (floats as JSON keeps them: exactly)."""
    entry = {"action": e.action, "before": _observation(e.before), "after": _observation(e.after),
             "status": e.status, "depleted": e.depleted, "follows": e.follows}
    if e.readings:
        entry["readings"] = [list(r) for r in e.readings]
    return entry


def experience_from(d: dict[str, Any]) -> Experience:
    """The record of a journal field (a line written before readings were kept has none)."""
    readings = tuple((int(li), float(t), float(y)) for li, t, y in d.get("readings", ()))
    return Experience(int(d["action"]), _from(d["before"]), _from(d["after"]), str(d["status"]),
                      bool(d["depleted"]), readings, bool(d.get("follows", False)))


class LearnedPlan:
    kind = "plan"

    def __init__(self, agent: Agent) -> None:
        policy = agent.policy
        assert isinstance(policy, ModelBasedPolicy)
        self.agent = agent
        self.policy = policy
        self.scenario = agent.scenario
        self.actions = policy.planner.planned_actions

    def reset(self) -> None:
        """No plan: the service makes one from the experience the journal gives back."""
        self.apply(empty_plan(len(self.actions)))

    def load_snapshot(self, path: Path) -> dict[str, Any]:
        plan, header = load_plan(self.scenario, self.actions, path)
        plan.version = int(header.get("plan_version", 0))
        self.apply(plan)
        return header

    def save_snapshot(self, path: Path, extra: dict[str, Any]) -> None:
        save_plan(self.policy.plan, self.scenario, self.actions, path, extra)

    def digest(self, bound_to: str) -> str:
        """Of the plan in use, bound to a journal digest (the snapshot's binding)."""
        return arrays_digest(plan_arrays(self.policy.plan, self.scenario, self.actions), bound_to)

    def step_extra(self, index: int) -> dict[str, Any]:
        """The experience record of update ``index`` (one per update, in order)."""
        return {"experience": experience_entry(self.policy.experience[index])}

    def covered(self, entry: dict[str, Any]) -> None:
        """A step the snapshot holds the plan after: its experience is still remembered."""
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
