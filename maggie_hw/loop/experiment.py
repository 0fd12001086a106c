"""The paper's protocol: explore, then exploit, measured per phase (Table 3).

A phase ends at the first decision at or after its end time (the skill running then
finishes inside it); the Q-tables carry over from one phase to the next. Which steps are
learned from is :func:`maggie_hw.loop.step.take_step`'s rule.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from maggie_hw.decision.agent import Agent
from maggie_hw.decision.observation import Observation
from maggie_hw.decision.policies import Policy
from maggie_hw.decision.schedule import PHASES
from maggie_hw.errors import MaggieError
from maggie_hw.loop.environment import Environment
from maggie_hw.loop.step import StepHook, take_step
from maggie_hw.scenario.model import Scenario
from maggie_hw.scenario.structure import check_same_structure
from maggie_hw.vocabulary import PhaseMetrics, policy_seed, seeds_for

STILL_DECISIONS = 10_000       # decisions in a row without robot time passing: a broken world

# A fresh policy for one run: (the scenario the learner is told, a seed of its own) -> policy.
PolicyFactory = Callable[[Scenario, np.random.SeedSequence], Policy]


@dataclass
class RunResult:
    seed: int
    policy: str
    phases: dict[str, PhaseMetrics] = field(default_factory=dict)
    agent: Agent | None = None


def told_of(world: Scenario, prior: Scenario | None) -> Scenario:
    """What the learner is told of ``world``: ``prior`` — which must have the world's objects,
    states and actions, or no decision could be carried out — or the world itself."""
    if prior is None or prior is world:
        return world
    check_same_structure(world, prior)
    return prior


def run_phase(env: Environment, agent: Agent, phase: str, hours: float, obs: Observation,
              on_step: StepHook | None = None) -> tuple[Observation, PhaseMetrics]:
    """Run decisions until the first decision at or after the phase's end time."""
    agent.set_phase(phase)
    env.take_metrics()
    end = env.time_s + hours * 3600.0
    decisions = still = 0
    while env.time_s < end:
        before = env.time_s
        step = take_step(env, agent, obs)
        decisions += 1
        still = still + 1 if env.time_s <= before else 0
        if still >= STILL_DECISIONS:
            raise MaggieError(f"robot time stands still: {STILL_DECISIONS:,} decisions in a row took "
                              "no time (the scenario's actions chosen last take 0 s?)")
        if on_step is not None:
            on_step(step)
        obs = step.after
    metrics = env.take_metrics()
    metrics.decisions = decisions
    return obs, metrics


def run_protocol(world: Scenario, policy: PolicyFactory, seed: int, env: Environment,
                 hours: dict[str, float] | None = None, on_step: StepHook | None = None,
                 prior: Scenario | None = None) -> RunResult:
    """Explore then exploit (hours from the personality unless given) on one seed of ``env``,
    the world ``world`` is.

    ``policy`` makes the run's policy (``runs.registry.policy_factory`` by name); ``prior`` is
    what the learner is told of the world (default: the world itself), checked here."""
    told = told_of(world, prior)
    world_seed, agent_rng = seeds_for(seed)
    agent = Agent(told, policy(told, policy_seed(seed)), agent_rng)
    obs, _ = env.reset(seed=world_seed)
    rules = agent.rules
    result = RunResult(seed, agent.policy.name, agent=agent)
    for phase in PHASES:
        h = rules[phase].hours if hours is None or phase not in hours else hours[phase]
        obs, result.phases[phase] = run_phase(env, agent, phase, h, obs, on_step)
    return result
