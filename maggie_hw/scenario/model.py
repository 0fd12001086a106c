"""The scenario as validated, index-based data.

A scenario is the robot's whole world as data: objects and their states, the actions on
each object with their own and collateral transitions, drives, motivations, external
stimuli, continuous levels (the battery), spontaneous events (a CD that ends) and the
learning personality. The loader turns a TOML file into these frozen records; everything
downstream works with integer indices so the hot loops never look names up.

A *state vector* is a tuple of one state index per object, in ``Scenario.objects`` order.

A world is not exact (docs/results.md, "The real world"): an action's run varies and may fail by itself
(:class:`Variation`), a level's board reports it with noise and a resolution
(:class:`Reading`), a battery fades per charge cycle, and the world's numbers may change at
given hours (:class:`DriftSpec`). All of it is off unless the file says so.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

from maggie_hw.scenario.wiring_model import WiringSpec

StateVector = tuple[int, ...]


@dataclass(frozen=True)
class Condition:
    """All of ``terms`` hold: each is (object index, allowed state indices)."""

    terms: tuple[tuple[int, frozenset[int]], ...] = ()

    def holds(self, states: Sequence[int]) -> bool:
        return all(states[obj] in allowed for obj, allowed in self.terms)


@dataclass(frozen=True)
class Transition:
    """Set object ``obj`` to ``to``, if it is in one of ``from_states`` (any state when None)."""

    obj: int
    to: int
    from_states: frozenset[int] | None = None

    def apply(self, states: list[int]) -> None:
        if self.from_states is None or states[self.obj] in self.from_states:
            states[self.obj] = self.to


@dataclass(frozen=True)
class Outcome:
    """One branch of an action's own result: the first branch whose condition holds wins."""

    when: Condition
    state: int


@dataclass(frozen=True)
class LevelTarget:
    """An action keeps running until level ``level`` is at least ``at_least``."""

    level: int
    at_least: float


DURATION_LAWS = ("lognormal", "uniform")


@dataclass(frozen=True)
class Variation:
    """How one run of an action differs from the next in the world; the defaults: not at all.

    ``spread`` is the coefficient of variation of its timed part, whose mean stays the
    action's ``duration_s``; ``law`` its distribution. ``failure_probability``: the run fails
    by itself (a navigation that does not arrive, an IR code the player misses) — it takes its
    timed part (or ``failure_s``: how long until the failure shows) and its own level rates,
    and none of its transitions happen. ``rate_spread``: its own level rates are multiplied,
    per run, by a factor of mean 1 and this coefficient of variation (a path longer than the
    last, a floor that drags)."""

    spread: float = 0.0
    law: str = "lognormal"
    failure_probability: float = 0.0
    rate_spread: float = 0.0
    failure_s: float | None = None

    @property
    def any(self) -> bool:
        return self.spread > 0 or self.failure_probability > 0 or self.rate_spread > 0


NO_VARIATION = Variation()


@dataclass(frozen=True)
class ActionSpec:
    """One action (skill) of one object."""

    name: str
    index: int                      # global index over all actions of the scenario
    obj: int                        # index of the object this action belongs to
    local: int                      # index within its object's actions
    from_states: frozenset[int]     # states of its object in which it is feasible
    duration_s: float
    outcomes: tuple[Outcome, ...]   # own result; empty = the object's state is unchanged
    collateral: tuple[Transition, ...]
    level_rates: tuple[tuple[int, float], ...]   # (level, per-second rate) while it runs
    succeeds_if: Condition
    satisfies: tuple[int, ...]      # drive indices satisfied when it succeeds
    until: LevelTarget | None
    variation: Variation = NO_VARIATION


@dataclass(frozen=True)
class ObjectSpec:
    name: str
    states: tuple[str, ...]
    initial: int
    actions: tuple[int, ...]        # global action indices, in local order
    # (state, condition): at a decision point the state is only ever seen with the condition
    # holding — how the robot tells it from another (near_on from near_off: by the music)
    seen_with: tuple[tuple[int, Condition], ...] = ()


@dataclass(frozen=True)
class SensedSpec:
    """A drive read off a level: clip(gain * (reference - level), 0, saturation)."""

    level: int
    gain: float
    reference: float


@dataclass(frozen=True)
class DriveSpec:
    name: str
    motivation: int
    weight: float                   # its weight in the wellbeing (eq 13)
    saturation: float
    growth_per_s: float
    satisfaction_s: float
    sensed: SensedSpec | None
    initial: float = 0.0


@dataclass(frozen=True)
class StimulusSpec:
    motivation: int
    when: Condition
    value: float


@dataclass(frozen=True)
class LevelRate:
    when: Condition
    rate_per_s: float


@dataclass(frozen=True)
class DepletionSpec:
    unless: Condition
    transitions: tuple[Transition, ...]
    inactive_s: float


@dataclass(frozen=True)
class Reading:
    """How a level's board reports it, as a fuel gauge does: a new reading every
    ``period_s`` (at instants its own timer sets, not the robot's), the truth plus a normal
    error of sd ``noise``, rounded to ``resolution`` (0: not rounded), clipped to the level's
    bounds — a full battery reads 99.6, 100, 99.8 ..."""

    noise: float = 0.0
    resolution: float = 0.0
    period_s: float = 1.0


@dataclass(frozen=True)
class LevelSpec:
    name: str
    initial: float
    minimum: float
    maximum: float
    default_rate_per_s: float
    rates: tuple[LevelRate, ...]
    depletion: DepletionSpec | None
    reading: Reading | None = None     # None: the robot reads the level exactly
    # capacity lost per cycle (each time the level is refilled to its maximum): every drain
    # (a negative rate) grows by 1 / (1 - fade_per_cycle) per cycle
    fade_per_cycle: float = 0.0


def until_patience_s(action: ActionSpec, level: LevelSpec, level_at_start: float) -> float:
    """How long an action with an ``until`` may run before it has failed ("deadline passed"):
    its timed part three times over, then 1.5 times the time the level's fastest rate would
    take from ``level_at_start`` — in whole units, so that the robot reading its battery to
    0.01 % and the world knowing it exactly give it the same — to the target, and a minute.
    A charger that stalls, or a contact that drops while charging, fails the action instead
    of holding the robot for ever — on the robot (its charge skill) and in the simulated
    world alike."""
    assert action.until is not None
    rate = max([r.rate_per_s for r in level.rates] + [level.default_rate_per_s])
    start = math.floor(level_at_start)
    expected = (action.until.at_least - start) / rate if rate > 0 else 0.0
    return 3.0 * action.duration_s + 1.5 * expected + 60.0


@dataclass(frozen=True)
class EventSpec:
    """A spontaneous change of the world, memoryless with mean ``mean_s`` while ``while_`` holds."""

    name: str
    while_: Condition
    mean_s: float
    transitions: tuple[Transition, ...]


@dataclass(frozen=True)
class DriftSpec:
    """From robot time ``at_s`` on, the world's numbers are ``numbers``' (a scenario of the
    same structure): the robot moved to another room, a worn part."""

    at_s: float
    numbers: Scenario


@dataclass(frozen=True)
class ExplorePersonality:
    hours: float = 6.0
    delta: float = 10.0
    alpha: float = 0.3
    alpha_hold_updates: int = 200
    alpha_final: float = 0.13
    alpha_final_update: int = 300


@dataclass(frozen=True)
class ExploitPersonality:
    hours: float = 6.0
    alpha: float = 0.0001
    temperature: float = 2.0


@dataclass(frozen=True)
class ModelBasedPersonality:
    """The settings of the ``model-based`` learner (not part of the paper)."""

    replan_every: int = 20              # decisions between two re-estimations of the numbers
    replan_tolerance: float = 0.1       # replan when an estimate moved by more than this (relative)
    prior_strength: float = 0.25        # how many observations the prior's numbers count for
    explore_tries: int = 1              # exploring, an action tried fewer times is taken first
    plan_rounds: int = 8                # sampling rounds of a plan: at random, then on the plan
    plan_decisions: int = 2500          # simulated decisions per round, at least
    plan_decisions_per_action: int = 350   # ... and at least this many per action planned over
    plan_epsilon: float = 0.2           # random choices in the rounds on the plan
    plan_check_hours: float = 6.0       # each round's plan is tried this long in the simulator,
    plan_check_runs: int = 2            # ... this many times; the best one is kept
    half_lives_h: tuple[float, ...] = (0.075, 0.15, 0.3)   # how far ahead a plan looks: the secure
                                        # time this far ahead counts half; each is tried
    wellbeing_weight: float = 0.001     # secure seconds first; then this x integral of Wb
    level_bins: int = 10                # bins of each watched level in the planning state
    change_z: float = 4.0               # a number whose last change_window_h of measurements
    change_window_h: float = 1.0        # ... disagree with the older ones by more than this many
                                        # standard errors forgets the older ones (0: never)
    change_min: float = 0.1             # ... and by at least this part of the larger of the two:
                                        # a change too small to act on is no change
    change_together: int = 2            # this many numbers changing within a window: the world
                                        # changed (the robot was moved): every number forgets (0: never)
    plan_worlds: int = 1                # 1: plan in the world as estimated; more: each round in
                                        # a world whose numbers are drawn from their intervals
    readings_horizon_h: float = 12.0    # a level's rates are fitted over this many robot-hours
                                        # of readings at most (0: all of them)
    memory_h: float = 168.0             # robot-hours of measurements the estimator keeps (older
                                        # ones are forgotten: what a robot's state carries stays
                                        # small however long it lives; 0: all of them)


@dataclass(frozen=True)
class Personality:
    gamma: float = 0.8
    initial_q: float = 1.0
    temperature_floor: float = 0.01
    explore: ExplorePersonality = field(default_factory=ExplorePersonality)
    exploit: ExploitPersonality = field(default_factory=ExploitPersonality)
    model_based: ModelBasedPersonality = field(default_factory=ModelBasedPersonality)


@dataclass(frozen=True)
class Scenario:
    name: str
    description: str
    source: str
    digest: str                     # sha256 of the normalised content, for saved tables
    objects: tuple[ObjectSpec, ...]
    actions: tuple[ActionSpec, ...]
    drives: tuple[DriveSpec, ...]
    motivations: tuple[str, ...]    # in tie-break order
    activation: float
    stimuli: tuple[StimulusSpec, ...]
    levels: tuple[LevelSpec, ...]
    events: tuple[EventSpec, ...]
    wellbeing_ideal: float
    secure: float
    personality: Personality
    drift: tuple[DriftSpec, ...] = ()
    wiring: WiringSpec | None = None        # how the robot's boards carry it (None: simulated only)

    @property
    def imperfect(self) -> bool:
        """Whether the world is anything but exact: variation, readings, fading or drift."""
        return bool(self.drift) or any(a.variation.any for a in self.actions) or any(
            lv.reading is not None or lv.fade_per_cycle > 0 for lv in self.levels)

    @property
    def inner_states(self) -> tuple[str, ...]:
        """The inner states: ``none`` (no motivation active) then each motivation."""
        return ("none",) + self.motivations

    def object_index(self, name: str) -> int:
        for i, o in enumerate(self.objects):
            if o.name == name:
                return i
        raise KeyError(name)

    def action_index(self, name: str) -> int:
        for a in self.actions:
            if a.name == name:
                return a.index
        raise KeyError(name)

    def state_index(self, obj: str, state: str) -> int:
        return self.objects[self.object_index(obj)].states.index(state)

    def state_names(self, states: Sequence[int]) -> dict[str, str]:
        return {o.name: o.states[s] for o, s in zip(self.objects, states)}
