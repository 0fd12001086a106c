"""One decision step — decide, run, learn — the same for the simulator and the service.

The agent chooses on the observation (dominant motivation, Boltzmann over Q, eqs 12-16);
the environment runs the skill; the agent learns from it only if it ran, as experience of
the world (eqs 9-11; ``vocabulary.learned_from``). The
protocol runner and ``maggied`` both call :func:`take_step`, and add around it only what is
theirs (phase ends, persistence, logging).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from maggie_hw.decision.agent import Agent, Decision, LearningUpdate
from maggie_hw.decision.observation import Observation
from maggie_hw.loop.environment import Environment
from maggie_hw.vocabulary import learned_from


@dataclass
class Step:
    """One decision and what came of it, for logs and plots."""

    phase: str
    before: Observation
    decision: Decision
    status: str
    reason: str
    reward: float
    after: Observation
    update: LearningUpdate | None
    info: dict[str, Any] = field(default_factory=dict)

    @property
    def start(self) -> Observation:
        """The world when the skill began (``info["start"]``): later than the decision on a
        robot whose clock ran on while it decided and wrote its journal."""
        return self.info.get("start", self.before)


StepHook = Callable[[Step], None]


def take_step(env: Environment, agent: Agent, obs: Observation) -> Step:
    """Decide on ``obs``, run the chosen skill in ``env``, learn if it ran."""
    phase = agent.phase
    decision = agent.decide(obs)
    after, reward, _, _, info = env.step(decision.action)
    status = info["status"]
    update = agent.learn(obs, decision.action, reward, after, info) if learned_from(info) else None
    return Step(phase, obs, decision, status, info.get("reason", ""), reward, after, update, info)
