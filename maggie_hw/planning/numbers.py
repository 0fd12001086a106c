"""The numbers an estimate puts into the prior, by where each goes: what ``Estimator`` found
(or drew from its intervals), and the scenario they make.

Each table holds only what was estimated; every number missing from it is the prior's own,
and a prior whose numbers were all kept is given back as it is.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields, replace

from maggie_hw.planning.samples import EPS
from maggie_hw.scenario.model import Reading, Scenario, Variation


@dataclass
class Numbers:
    """A scenario's numbers as estimated, in the scenario's own units (per second)."""

    durations: dict[int, float] = field(default_factory=dict)                    # action -> s
    variation: dict[int, Variation] = field(default_factory=dict)                # action ->
    action_rates: dict[tuple[int, int], float] = field(default_factory=dict)     # (action, level) ->
    level_default: dict[int, float] = field(default_factory=dict)                # level ->
    level_rules: dict[tuple[int, int], float] = field(default_factory=dict)      # (level, rule) ->
    readings: dict[int, Reading | None] = field(default_factory=dict)            # level ->
    growth: dict[int, float] = field(default_factory=dict)                       # drive ->
    saturation: dict[int, float] = field(default_factory=dict)                   # drive ->
    satisfaction: dict[int, float] = field(default_factory=dict)                 # drive -> s
    event_means: dict[int, float] = field(default_factory=dict)                  # event -> s

    def copy(self) -> Numbers:
        """Tables of their own (the records in them shared: they are frozen)."""
        return Numbers(**{f.name: dict(getattr(self, f.name)) for f in fields(self)})

    def scenario(self, prior: Scenario) -> Scenario:
        """``prior`` with these numbers put in (and no drift: the estimate is of now)."""
        actions = []
        for a in prior.actions:
            d = max(self.durations.get(a.index, a.duration_s), 0.0)
            v = self.variation.get(a.index, a.variation)
            if a.level_rates or d != a.duration_s or v != a.variation:
                rates = tuple((li, self.action_rates.get((a.index, li), r)) for li, r in a.level_rates)
                a = replace(a, duration_s=d, variation=v, level_rates=rates)
            actions.append(a)             # nothing estimated differs: the prior's own
        drives = tuple(replace(d, growth_per_s=max(self.growth.get(i, d.growth_per_s), 0.0),
                               saturation=max(self.saturation.get(i, d.saturation), EPS),
                               satisfaction_s=max(self.satisfaction.get(i, d.satisfaction_s), 0.0))
                       for i, d in enumerate(prior.drives))
        levels = tuple(replace(lv, default_rate_per_s=self.level_default.get(li, lv.default_rate_per_s),
                               rates=tuple(replace(r, rate_per_s=self.level_rules.get((li, ri), r.rate_per_s))
                                           for ri, r in enumerate(lv.rates)),
                               reading=self.readings.get(li, lv.reading))
                       for li, lv in enumerate(prior.levels))
        events = tuple(replace(ev, mean_s=self.event_means.get(i, ev.mean_s))
                       for i, ev in enumerate(prior.events))
        return replace(prior, actions=tuple(actions), drives=drives, levels=levels, events=events, drift=())
