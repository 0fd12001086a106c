"""A coarse state for planning: object states, bins of the growing drives and of the levels.

The paper's state (dominant motivation x object states) hides what a plan needs to know
ahead: how close boredom is to activating, how much battery is left. This abstraction adds
a few bins of each growing drive (edges at half its activation level, at the activation
level and halfway to its saturation) and of each level a depletion or a sensed drive
depends on (equal bins between its minimum and maximum, the maximum its own bin). It is
built from the scenario's structure and the robot's own constants (activation, the levels'
bounds), never from the numbers a world may get wrong.

The key is one integer (mixed radix, of any size); a plan holds rows only for the keys its
samples reached.
"""

from __future__ import annotations

import bisect
from collections.abc import Sequence

from maggie_hw.decision.observation import Observation
from maggie_hw.decision.wellbeing import Wellbeing
from maggie_hw.scenario.model import Scenario


class StateAbstraction:
    def __init__(self, scenario: Scenario, level_bins: int = 10,
                 objects: Sequence[int] | None = None, wellbeing_edges: Sequence[float] = ()) -> None:
        self.scenario = scenario
        self.wellbeing = Wellbeing.of(scenario)
        self.wb_edges = tuple(scenario.secure + e for e in wellbeing_edges)
        self.objects = tuple(range(len(scenario.objects))) if objects is None else tuple(objects)
        L = scenario.activation
        self.drives: list[tuple[int, tuple[float, ...]]] = []       # (drive, bin edges)
        for i, d in enumerate(scenario.drives):
            if d.sensed is None and d.growth_per_s > 0:
                edges = sorted({e for e in (1e-9, L / 2, L, (L + d.saturation) / 2)
                                if 0 < e < d.saturation})
                self.drives.append((i, tuple(edges)))
        watched = {d.sensed.level for d in scenario.drives if d.sensed is not None}
        watched |= {i for i, lv in enumerate(scenario.levels) if lv.depletion is not None}
        self.levels: list[tuple[int, tuple[float, ...]]] = []
        for i in sorted(watched):
            lv = scenario.levels[i]
            step = (lv.maximum - lv.minimum) / level_bins
            level_edges = tuple(lv.minimum + step * k for k in range(1, level_bins)) + (lv.maximum - 1e-9,)
            self.levels.append((i, level_edges))
        radix = [len(scenario.objects[o].states) for o in self.objects]
        radix += [len(e) + 1 for _, e in self.drives] + [len(e) + 1 for _, e in self.levels]
        if self.wb_edges:
            radix.append(len(self.wb_edges) + 1)
        self.radix = tuple(radix)
        n = 1
        for r in radix:
            n *= r
        self.size = n

    def key(self, obs: Observation) -> int:
        """The abstract state of ``obs``, in [0, size)."""
        k = 0
        radix = iter(self.radix)
        for o in self.objects:
            k = k * next(radix) + obs.states[o]
        for d, edges in self.drives:
            k = k * next(radix) + bisect.bisect_right(edges, obs.drives[d])
        for lv, edges in self.levels:
            k = k * next(radix) + bisect.bisect_right(edges, obs.levels[lv])
        if self.wb_edges:
            k = k * next(radix) + bisect.bisect_right(self.wb_edges, self.wellbeing.value(obs.drives))
        return k

    def describe(self, key: int) -> dict[str, object]:
        """The parts of an abstract state, by name (for reports and tests)."""
        parts: list[int] = []
        for r in reversed(self.radix):
            key, part = divmod(key, r)
            parts.append(part)
        parts.reverse()
        s = self.scenario
        out: dict[str, object] = {}
        it = iter(parts)
        for o in self.objects:
            out[s.objects[o].name] = s.objects[o].states[next(it)]
        for d, _ in self.drives:
            out[s.drives[d].name] = f"bin {next(it)}"
        for lv, _ in self.levels:
            out[s.levels[lv].name] = f"bin {next(it)}"
        return out
