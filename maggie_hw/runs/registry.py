"""Every policy by name, ready for the protocol runner: the paper's four and ``model-based`` —
the one place a name becomes a policy.

The paper's policies are tables the decision package builds alone; ``model-based`` needs a
planner that runs the simulator, which is why the registry lives here, above ``planning``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from maggie_hw.decision.layout import ActionLayout
from maggie_hw.decision.model_based import ModelBasedPolicy, load_plan, save_plan
from maggie_hw.decision.policies import ALL_POLICIES, MODEL_BASED, Policy, make_policy
from maggie_hw.decision.qtables import load_tables, save_tables
from maggie_hw.errors import ConfigError
from maggie_hw.loop.experiment import PolicyFactory
from maggie_hw.planning.planner import SimPlanner
from maggie_hw.scenario.model import Scenario


def policy_factory(name: str, initial_tables: str | Path | None = None) -> PolicyFactory:
    """``factory(scenario, seed)`` -> a fresh policy for one run on ``scenario`` (the one the
    learner is told: the prior), started from ``initial_tables`` if given (a file of
    ``maggie train``, for a scenario of the same structure)."""
    if name == MODEL_BASED:
        def model_based(scenario: Scenario, seed: np.random.SeedSequence) -> Policy:
            plan_seed, act_seed = seed.spawn(2)
            planner = SimPlanner(scenario, plan_seed)
            plan = None if initial_tables is None else \
                load_plan(scenario, planner.planned_actions, initial_tables)[0]
            return ModelBasedPolicy(scenario, planner, np.random.default_rng(act_seed), plan=plan)
        return model_based
    if name not in ALL_POLICIES:
        raise ConfigError(f"unknown policy {name!r} (expected one of {', '.join(ALL_POLICIES)})")

    def table(scenario: Scenario, seed: np.random.SeedSequence) -> Policy:
        policy = make_policy(name, ActionLayout(scenario), scenario.personality.initial_q)
        if initial_tables is not None:
            if policy.tables is None:
                raise ConfigError(f"{name!r} has no tables to start from ({initial_tables})")
            load_tables(policy.tables, initial_tables, numbers_may_differ=True)
        return policy
    return table


def save_policy(policy: Policy, scenario: Scenario, path: str | Path,
                extra: dict[str, Any] | None = None) -> None:
    """Write what ``policy`` has learned: its Q-tables, or ``model-based``'s latest plan."""
    if isinstance(policy, ModelBasedPolicy):
        save_plan(policy.plan, scenario, policy.planner.planned_actions, path, extra)
    elif policy.tables is not None:
        save_tables(policy.tables, path, extra)
    else:
        raise ConfigError(f"{policy.name!r} learns nothing: there is no table to write")
