"""The decision loop's brain: perceive -> dominant motivation -> select -> learn.

The agent is given observations (object states and drives), never the world itself; it
owns the policy's tables, the phase and the update count that drives the alpha schedule.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from maggie_hw.decision.layout import ActionLayout, Actions, FeasibleTracker
from maggie_hw.decision.motivation import MotivationModel
from maggie_hw.decision.observation import Experience, Observation, kept_readings
from maggie_hw.decision.policies import Policy, make_policy
from maggie_hw.decision.schedule import PHASES, PhaseRule, phase_rules
from maggie_hw.decision.selection import boltzmann_choice, boltzmann_choice_array
from maggie_hw.decision.wellbeing import Wellbeing
from maggie_hw.errors import ConfigError, InfeasibleActionError
from maggie_hw.scenario.model import Scenario


@dataclass(frozen=True)
class Decision:
    inner: int
    action: int
    feasible: Actions                   # a tuple; a numpy array in a large world
    values: Sequence[float] | np.ndarray
    temperature: float


@dataclass(frozen=True)
class LearningUpdate:
    """One completed update: enough to replay it exactly."""

    index: int
    phase: str
    action: int
    inner: int
    states: tuple[int, ...]
    reward: float
    inner_next: int
    states_next: tuple[int, ...]
    alpha: float
    q_before: float
    q_after: float


class Agent:
    def __init__(self, scenario: Scenario, policy: str | Policy, rng: np.random.Generator,
                 phase: str = "explore") -> None:
        self.scenario = scenario
        self.layout = ActionLayout(scenario)
        self.motivation = MotivationModel(scenario)
        self.wellbeing = Wellbeing.of(scenario)
        self.personality = scenario.personality
        self.policy = (make_policy(policy, self.layout, self.personality.initial_q)
                       if isinstance(policy, str) else policy)
        self.rng = rng
        self.rules = phase_rules(self.personality)
        self.rule: PhaseRule = self.rules["explore"]
        self.set_phase(phase)
        self.updates = 0            # completed learning updates, all phases
        self._decisions = 0
        self._learned_at = -2       # the decision the last update learned from
        self._last: tuple[Observation | None, int] = (None, 0)
        self._feasible = FeasibleTracker(self.layout) if self.layout.large else None

    @property
    def phase(self) -> str:
        return self.rule.name

    def set_phase(self, phase: str) -> None:
        if phase not in PHASES:
            raise ConfigError(f"unknown phase {phase!r} (expected one of {', '.join(PHASES)})")
        self.rule = self.rules[phase]

    def inner_state(self, obs: Observation) -> int:
        """The dominant motivation for ``obs``; the loop asks twice per observation, so the
        last answer is kept."""
        last, inner = self._last
        if obs is not last:
            inner = self.motivation.dominant(obs.drives, obs.states)
            self._last = (obs, inner)
        return inner

    def decide(self, obs: Observation) -> Decision:
        """Select an action for ``obs`` by Boltzmann over the feasible actions (eqs 15-16).

        In a large world the feasible set is kept up to date by the objects that changed and
        the choice is made over numpy arrays; with a few actions, over lists, as the paper's
        robot does — the same equations either way."""
        inner = self.inner_state(obs)
        self._decisions += 1
        if self._feasible is not None:
            return self._decide_many(obs, inner, self._feasible.array(obs.states))
        feasible = self.layout.feasible(obs.states)
        if not feasible:
            raise InfeasibleActionError(
                f"no action is feasible in {self.scenario.state_names(obs.states)}")
        chosen = self.policy.choose(obs, feasible, exploring=self.phase == "explore")
        if chosen is not None:                   # a policy that chooses by itself
            choice, values = chosen
            return Decision(inner, feasible[choice], feasible, tuple(values), 0.0)
        values = self.policy.values(inner, obs.states, feasible)
        t = self.rule.temperature(values, self.personality.temperature_floor)
        choice = boltzmann_choice(values, t, self.rng.random())
        return Decision(inner, feasible[choice], feasible, tuple(values), t)

    def _decide_many(self, obs: Observation, inner: int, feasible: np.ndarray) -> Decision:
        if not len(feasible):
            raise InfeasibleActionError(
                f"no action is feasible in {self.scenario.state_names(obs.states)}")
        chosen = self.policy.choose(obs, feasible, exploring=self.phase == "explore")
        if chosen is not None:
            choice, values = chosen
            return Decision(inner, int(feasible[choice]), feasible, values, 0.0)
        q = self.policy.values_array(inner, obs.states, feasible)
        t = self.rule.temperature(q, self.personality.temperature_floor)
        choice = boltzmann_choice_array(q, t, self.rng.random())
        return Decision(inner, int(feasible[choice]), feasible, q, t)

    def learn(self, before: Observation, action: int, reward: float,
              after: Observation, info: dict[str, Any] | None = None) -> LearningUpdate:
        """Make the update for an action that ran (succeeded or failed); ``info`` is the
        environment's account of the step (its outcome, whether a depletion happened)."""
        info = info or {}
        follows = self._learned_at == self._decisions - 1    # nothing unrecorded ran between
        self._learned_at = self._decisions
        began = info.get("start", before)                    # the world when the skill began
        moves = info.get("moves")
        self.policy.observe(Experience(action, began, after, str(info.get("status", "")),
                                       bool(info.get("depleted", False)),
                                       kept_readings(info.get("readings", ())), follows,
                                       None if moves is None else tuple(moves)))
        inner = self.inner_state(before)
        inner_next = self.inner_state(after)
        explore_updates = self.updates if self.rule.fixed_alpha is None else 0
        alpha = self.rule.alpha(explore_updates, self.personality)
        q_before, q_after = self.policy.learn(action, inner, before.states, reward, inner_next,
                                              after.states, alpha, self.personality.gamma)
        update = LearningUpdate(self.updates, self.phase, action, inner, before.states, reward,
                                inner_next, after.states, alpha, q_before, q_after)
        self.updates += 1
        return update
