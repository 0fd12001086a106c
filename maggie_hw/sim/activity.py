"""What runs in the world: an action's activity and where it is in its timeline, the robot
sitting out a depletion, what happened meanwhile, and how one run's variation is drawn.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from maggie_hw.scenario.model import ActionSpec, Variation
from maggie_hw.vocabulary import FAILED

INF = math.inf
FAILED_BY_ITSELF = "failed by itself"


def duration_factor(rng: np.random.Generator, v: Variation) -> float:
    """One run's factor on its timed part: mean 1, coefficient of variation ``v.spread``."""
    if v.law == "uniform":
        return 1.0 + math.sqrt(3.0) * v.spread * (2.0 * float(rng.random()) - 1.0)
    return spread_factor(rng, v.spread)


def spread_factor(rng: np.random.Generator, cv: float) -> float:
    """A lognormal factor of mean 1 and coefficient of variation ``cv``."""
    s2 = math.log1p(cv * cv)
    return math.exp(math.sqrt(s2) * float(rng.standard_normal()) - s2 / 2)


@dataclass
class Activity:
    """An action the world is running for the robot, and where it is in its timeline.

    ``stage`` runs "timed" -> ("until") -> "done", or to "inactive" -> "done" on depletion.
    """

    action: ActionSpec
    started_s: float
    stage: str
    stage_end_s: float              # end of the "timed" or "inactive" stage
    status: str | None = None       # succeeded / failed / canceled, once known
    reason: str = ""
    success_pending: bool = True    # succeeds_if held at the end of the timed part
    ended_s: float = INF
    fails: bool = False             # this run fails by itself at the end of its timed part
    rate_factor: float = 1.0        # this run's factor on the action's own level rates
    deadline_s: float = INF         # an action with an until has failed by then


@dataclass
class Inactivity:
    """The robot carried to the dock after a depletion between actions: nothing can start
    before ``stage_end_s``. ``stage`` runs "inactive" -> "done"."""

    started_s: float
    stage_end_s: float
    reason: str
    stage: str = "inactive"
    status: str = FAILED
    ended_s: float = INF


@dataclass
class WorldEvent:
    time_s: float
    name: str
    detail: str = ""


@dataclass
class ActionResult:
    action: int
    status: str
    reason: str
    started_s: float
    ended_s: float
    events: list[WorldEvent] = field(default_factory=list)
    moves: list[tuple[int, int, float]] = field(default_factory=list)   # (object, to, time)


def begun(spec: ActionSpec, t: float, rng: np.random.Generator | None) -> Activity:
    """``spec`` begun at ``t``: its timed part as the scenario says, or, for an action that
    varies, this run's own, drawn from ``rng`` (the action's stream) in the same order every
    run — whether it fails by itself, its duration and its rates' factor."""
    v = spec.variation
    if rng is None:
        return Activity(spec, t, "timed", t + spec.duration_s)
    fails = v.failure_probability > 0 and float(rng.random()) < v.failure_probability
    factor = duration_factor(rng, v) if v.spread > 0 else 1.0
    rate_factor = spread_factor(rng, v.rate_spread) if v.rate_spread > 0 else 1.0
    timed = v.failure_s if fails and v.failure_s is not None else spec.duration_s * factor
    return Activity(spec, t, "timed", t + timed, fails=fails, rate_factor=rate_factor)
