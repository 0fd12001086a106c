"""Every policy by name, ready for the protocol runner: the paper's four and ``model-based``.

The paper's policies are tables the decision package builds alone; ``model-based`` needs a
planner that runs the simulator, which is why the factories live here, above ``sim`` —
and so does ``simulate``, one protocol run on the fast simulator by policy name.
"""

from __future__ import annotations

import numpy as np

from maggie_hw.decision.layout import ActionLayout
from maggie_hw.decision.model_based import ModelBasedPolicy
from maggie_hw.decision.policies import ALL_POLICIES, MODEL_BASED, Policy, make_policy
from maggie_hw.errors import ConfigError
from maggie_hw.loop.protocol import PolicyFactory, RunResult, run_protocol
from maggie_hw.loop.step import StepHook
from maggie_hw.planning.planner import SimPlanner
from maggie_hw.scenario.model import Scenario
from maggie_hw.scenario.structure import check_same_structure
from maggie_hw.sim.env import SimEnv


def policy_factory(name: str) -> PolicyFactory:
    """``factory(scenario, seed)`` -> a fresh policy for one run on ``scenario`` (the one the
    learner is told: the prior)."""
    if name == MODEL_BASED:
        def model_based(scenario: Scenario, seed: np.random.SeedSequence) -> Policy:
            plan_seed, act_seed = seed.spawn(2)
            planner = SimPlanner(scenario, plan_seed)
            return ModelBasedPolicy(scenario, planner, np.random.default_rng(act_seed))
        return model_based
    if name not in ALL_POLICIES:
        raise ConfigError(f"unknown policy {name!r} (expected one of {', '.join(ALL_POLICIES)})")

    def table(scenario: Scenario, seed: np.random.SeedSequence) -> Policy:
        return make_policy(name, ActionLayout(scenario), scenario.personality.initial_q)
    return table


def simulate(scenario: Scenario, policy: str, seed: int, hours: dict[str, float] | None = None,
             on_step: StepHook | None = None, prior: Scenario | None = None) -> RunResult:
    """One run of the protocol on a fresh simulated ``scenario``, the learner told ``prior``."""
    if prior is not None:
        check_same_structure(scenario, prior)
    return run_protocol(scenario, policy_factory(policy), seed, SimEnv(scenario), hours=hours,
                        on_step=on_step, prior=prior)
