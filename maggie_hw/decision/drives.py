"""The robot's drives over time (paper §7.1).

A growing drive rises linearly up to its saturation; once satisfied it drops to 0 and
stays there for its satisfaction time. A sensed drive is read off a level (energy from the
battery) and clipped to [0, saturation]. Between breakpoints (a saturation reached, a
satisfaction time ending) every growing drive is linear in time, which is what lets the
simulated lab and the robot integrate wellbeing exactly.

The same class serves the fast simulator (advanced by the world, piece by piece) and the
robot (advanced by the clock, with the battery level its driver last reported). A world that
drifts (``[[drift]]``) changes how the drives grow at given times; a drift time is one more
breakpoint, so both sides switch at the same moment.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

from maggie_hw.scenario.model import DriveSpec, Scenario

EPS = 1e-9

# called with (drive values at a piece's start, at its end, its length)
PieceHook = Callable[[tuple[float, ...], tuple[float, ...], float], None]


class Drives:
    def __init__(self, scenario: Scenario) -> None:
        self._base = scenario.drives
        self._schedule = [(d.at_s, d.numbers.drives) for d in scenario.drift]
        self.reset()

    def reset(self) -> None:
        self._tune(self._base)
        self._next = 0                       # the first drift not yet applied
        self.grown = [d.initial for d in self.specs]
        self.frozen_until = [0.0] * len(self.specs)

    def _tune(self, specs: tuple[DriveSpec, ...]) -> None:
        self.specs = specs
        # level index -> level values at which a sensed drive's clipping starts or ends
        self.kinks: dict[int, tuple[float, ...]] = {}
        for d in specs:
            if d.sensed is not None:
                s = d.sensed
                self.kinks[s.level] = self.kinks.get(s.level, ()) + (
                    s.reference, s.reference - d.saturation / s.gain)

    def _drift_to(self, t: float) -> None:
        """Apply every drift due by ``t``."""
        while self._next < len(self._schedule) and t >= self._schedule[self._next][0] - EPS:
            self._tune(self._schedule[self._next][1])
            self._next += 1
            self.grown = [min(g, d.saturation) for g, d in zip(self.grown, self.specs)]

    def values(self, levels: Sequence[float]) -> tuple[float, ...]:
        out = []
        for i, d in enumerate(self.specs):
            if d.sensed is None:
                out.append(self.grown[i])
            else:
                raw = d.sensed.gain * (d.sensed.reference - levels[d.sensed.level])
                out.append(min(max(raw, 0.0), d.saturation))
        return tuple(out)

    def growth_rates(self, t: float) -> list[float]:
        """Per-second growth of each drive at time ``t`` (0 while frozen, saturated or sensed)."""
        if self._schedule:
            self._drift_to(t)
        rates = []
        for i, d in enumerate(self.specs):
            grows = (d.sensed is None and d.growth_per_s > 0 and t >= self.frozen_until[i] - EPS
                     and self.grown[i] < d.saturation)
            rates.append(d.growth_per_s if grows else 0.0)
        return rates

    def next_change(self, t: float, rates: Sequence[float]) -> float:
        """Time from ``t`` to the next breakpoint of any growing drive (inf if none)."""
        h = math.inf
        for i, d in enumerate(self.specs):
            if rates[i] > 0:
                h = min(h, (d.saturation - self.grown[i]) / rates[i])
            elif t < self.frozen_until[i] - EPS:
                h = min(h, self.frozen_until[i] - t)
        if self._next < len(self._schedule):
            h = min(h, max(self._schedule[self._next][0] - t, 0.0))
        return h

    def grow(self, rates: Sequence[float], h: float) -> None:
        for i, r in enumerate(rates):
            if r:
                self.grown[i] = min(self.grown[i] + r * h, self.specs[i].saturation)

    def satisfy(self, drive: int, t: float) -> None:
        """The drive is satisfied at ``t``: 0, and frozen for its satisfaction time."""
        if self._schedule:
            self._drift_to(t)
        self.grown[drive] = 0.0
        self.frozen_until[drive] = t + self.specs[drive].satisfaction_s

    def advance(self, t0: float, t1: float, levels: Sequence[float],
                on_piece: PieceHook | None = None) -> None:
        """Grow from ``t0`` to ``t1`` with ``levels`` held constant, piece by piece;
        ``on_piece(values_before, values_after, h)`` is called for each linear piece."""
        t = t0
        while t < t1 - EPS:
            rates = self.growth_rates(t)
            h = min(t1 - t, self.next_change(t, rates))
            before = self.values(levels) if on_piece else ()
            self.grow(rates, h)
            t += h
            if on_piece:
                on_piece(before, self.values(levels), h)
