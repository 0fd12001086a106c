"""A battery depletion as the robot lives it: seen once, counted once, then sat out.

The depletion is seen by the battery board's cut-off (``perception``), not by the level: a
gauge's reading of its minimum may be noise. No skill starts until the scenario's inactive
time has passed. It runs from the rescue — the moment the robot perceives the depletion's
``set`` transitions, in the lab being carried to the dock — or, if no rescue is seen, from
the depletion itself.
"""

from __future__ import annotations

import math

from maggie_hw.scenario.model import DepletionSpec


class DepletionWatch:
    """The robot's account of its last depletion: until when it is inactive, whether the next
    step's ``info`` has yet to say it, whether it came during the running skill."""

    def __init__(self, spec: DepletionSpec | None) -> None:
        self.spec = spec
        self.inactive_s = spec.inactive_s if spec else 0.0
        self.until = -math.inf              # robot time before which no skill starts
        self.rescue_pending = False         # seen, its rescue not yet
        self.unreported = False             # seen since the last step's info said so
        self.in_skill = False               # seen while the running skill ran

    def reset(self) -> None:
        """Robot time begins: no depletion is held against it."""
        self.until = -math.inf
        self.unreported = self.rescue_pending = False

    def seen(self, now: float, in_skill: bool) -> None:
        """A depletion at robot time ``now``: inactive from now, unless a rescue is seen later."""
        self.unreported = True
        self.until = now + self.inactive_s
        self.rescue_pending = self.spec is not None and bool(self.spec.transitions)
        self.in_skill = self.in_skill or in_skill

    def after_event(self, states: tuple[int, ...], now: float) -> None:
        """The object states after an event: a rescue, once all its transitions are seen,
        starts the inactive time again from ``now``."""
        if self.rescue_pending and self.spec is not None \
                and all(states[t.obj] == t.to for t in self.spec.transitions):
            self.rescue_pending = False
            self.until = now + self.inactive_s

    def take_unreported(self) -> bool:
        """Whether a depletion is yet to be said by a step's ``info`` (said once)."""
        said, self.unreported = self.unreported, False
        return said
