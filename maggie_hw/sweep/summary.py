"""A results table summarised: per setting (everything but the seed), a metric's mean ± 95 % CI.

A setting is the world, what the learner was told, the policy, the protocol's hours and the
varied keys' values. Marginals over one or two keys (for the report's plots) average, for each
seed, the settings that share those keys' values, then take the CI over seeds: the seeds are
what is independent, not the settings.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

from maggie_hw.decision.schedule import PHASES
from maggie_hw.errors import ConfigError
from maggie_hw.loop.stats import mean_ci95
from maggie_hw.sweep.spec import DEFAULT_METRIC, metric_problem
from maggie_hw.sweep.table import Table


@dataclass
class Setting:
    scenario: str
    prior: str
    policy: str
    hours: tuple[float, ...]             # per phase
    values: tuple[Any, ...]              # per key; None: the scenario's own
    by_seed: dict[int, float] = field(default_factory=dict)

    @property
    def mean_ci(self) -> tuple[float, float]:
        return mean_ci95(list(self.by_seed.values()))

    @property
    def line(self) -> tuple[str, str, str, tuple[float, ...]]:
        """What tells one curve of a plot from another: all but the varied keys."""
        return self.scenario, self.prior, self.policy, self.hours


def check_metric(metric: str) -> tuple[str, str]:
    if (problem := metric_problem(metric)) is not None:
        raise ConfigError(f"--metric: {problem}")
    phase, _, figure = metric.partition(".")
    return phase, figure


def lower_is_better(metric: str) -> bool:
    """Depletions are counted to be avoided; every other figure is ordered highest first."""
    return metric.endswith(".depletions")


def has_a_best(metric: str) -> bool:
    """Whether more (or, for depletions, less) of ``metric`` is better: the secure area and
    the mean Wb are, depletions the other way; how many decisions a phase made or how long
    it lasted are neither — a table marks their highest, not a best."""
    return metric.rpartition(".")[2] in ("secure_fraction", "wellbeing_mean", "depletions")


def settings(table: Table, metric: str = DEFAULT_METRIC) -> list[Setting]:
    """The table's settings, in the order they first appear, each with its metric per seed."""
    phase, figure = check_metric(metric)
    runs: dict[str, dict[str, dict[str, Any]]] = {}
    for row in table.rows:
        runs.setdefault(row["run_id"], {})[row["phase"]] = row
    out: dict[str, Setting] = {}
    for phases in runs.values():
        row = phases[phase]
        hours = tuple(phases[p]["hours"] for p in PHASES)
        values = tuple(row[k] for k in table.keys)
        key = json.dumps([row["scenario"], row["prior"], row["policy"], hours, values])
        s = out.setdefault(key, Setting(row["scenario"], row["prior"], row["policy"], hours, values))
        s.by_seed[row["seed"]] = float(row[figure])
    return list(out.values())


def marginal(group: Sequence[Setting], keys: Sequence[str], on: Sequence[str]) -> dict[str, Setting]:
    """The settings of one line averaged over every key but ``on``: per seed, the mean of the
    settings sharing ``on``'s values; keyed by those values (as JSON)."""
    index = [keys.index(k) for k in on]
    cells: dict[str, dict[int, list[float]]] = {}
    first: dict[str, Setting] = {}
    for s in group:
        point = json.dumps([s.values[i] for i in index])
        first.setdefault(point, s)
        for seed, v in s.by_seed.items():
            cells.setdefault(point, {}).setdefault(seed, []).append(v)
    out = {}
    for point, seeds in cells.items():
        s = first[point]
        out[point] = Setting(s.scenario, s.prior, s.policy, s.hours,
                             tuple(s.values[i] for i in index),
                             {seed: sum(v) / len(v) for seed, v in seeds.items()})
    return out


def varied(table: Table, all_settings: Sequence[Setting]) -> list[str]:
    """The keys that take more than one value in the table."""
    return [k for i, k in enumerate(table.keys)
            if len({json.dumps(s.values[i]) for s in all_settings}) > 1]
