"""The fast adapter: the world as the decision loop's environment (``loop.Environment``).

``reset(seed)`` starts the scenario's initial world; ``step(action)`` runs the action as a
jump in simulated time and returns (observation, reward, terminated, truncated, info)
with reward = Wb after - Wb before (eq 14). The robot never terminates: it lives on.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from maggie_hw.decision.observation import Observation
from maggie_hw.errors import InfeasibleActionError
from maggie_hw.scenario.model import Scenario
from maggie_hw.sim.world import World
from maggie_hw.vocabulary import REJECTED, PhaseMetrics


class SimEnv:
    def __init__(self, scenario: Scenario) -> None:
        self.scenario = scenario
        self.world = World(scenario)

    def reset(self, seed: int | np.random.SeedSequence | None = None) -> tuple[Observation, dict[str, Any]]:
        self.world.reset(np.random.default_rng(seed))
        return self.world.observation(), {}

    @property
    def time_s(self) -> float:
        return self.world.t

    def step(self, action: int) -> tuple[Observation, float, bool, bool, dict[str, Any]]:
        world = self.world
        before = world.observation().drives if world.gauges else world.drive_values()
        mark = world.metrics.mark()
        try:
            result = world.run(action)
        except InfeasibleActionError as exc:
            return world.observation(), 0.0, False, False, {
                "status": REJECTED, "reason": str(exc), **world.metrics.since(mark)}
        obs = world.observation()
        reward = world.wellbeing.reward(before, obs.drives)
        info: dict[str, Any] = {
            "status": result.status, "reason": result.reason, "started_s": result.started_s,
            "ended_s": result.ended_s, "events": result.events, "moves": tuple(result.moves),
            **world.metrics.since(mark)}
        if world.gauges:                     # what the boards read while it ran
            info["readings"] = tuple(world.readings_between(result.started_s, result.ended_s))
        return obs, reward, False, False, info

    def take_metrics(self) -> PhaseMetrics:
        """The exact metrics since the last call (see ``World.take_metrics``)."""
        return self.world.take_metrics()

