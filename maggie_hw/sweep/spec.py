"""A sweep spec: which worlds, learners and seeds, and which scenario keys to vary.

A spec is a TOML file, validated on load like a scenario (errors name the file, the key, its
line and what was expected)::

    [sweep]
    name = "lab-gamma-delta"          # names the Optuna study (default: the file's stem)
    scenarios = ["lab"]               # bundled names or paths (relative to this file)
    policies = ["oql"]
    seeds = 20                        # seeds 0..19, or a list of seeds
    # prior = "lab"                   # what the learner is told (default: the world itself)
    # hours = { explore = 6.0, exploit = 6.0 }   # protocol hours (default: the personality's)

    [grid.personality]                # a grid: every combination of these values
    gamma = [0.6, 0.7, 0.8, 0.9]
    explore.delta = [2.0, 5.0, 10.0, 20.0]

or, instead of ``[grid]``, a search over ranges (:mod:`maggie_hw.sweep.search`)::

    [search]
    trials = 40
    metric = "exploit.secure_fraction"     # a phase and a Table 3 figure
    direction = "maximize"
    holdout_seeds = 20                     # seeds after the tuned ones, to judge the best on
    [search.ranges.personality]
    gamma = { low = 0.5, high = 0.95 }
    explore.delta = { low = 1.0, high = 50.0, log = true }
    explore.alpha_hold_updates = { low = 50, high = 400 }    # whole numbers: an integer range
    exploit.temperature = { choices = [0.5, 1.0, 2.0] }

The keys under ``[grid]`` and ``[search.ranges]`` are paths into the scenario file: any of
its numbers can be varied, the personality's, a drive's weight or the secure threshold alike.
Every combination is validated against every scenario before a single run starts.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import tomllib
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from maggie_hw.decision.policies import ALL_POLICIES
from maggie_hw.decision.schedule import PHASES
from maggie_hw.errors import ConfigFileError, ScenarioError
from maggie_hw.scenario.loader import OverrideSource, parse_scenario, scenario_text
from maggie_hw.scenario.model import Scenario
from maggie_hw.tomlfile import TomlChecker, key_parts, read_toml

METRICS = ("secure_fraction", "wellbeing_mean", "depletions", "decisions")
DEFAULT_METRIC = "exploit.secure_fraction"


def metric_problem(metric: str) -> str | None:
    """Why ``metric`` is not a phase and a Table 3 figure ("exploit.secure_fraction"), or None."""
    phase, _, figure = metric.partition(".")
    if phase in PHASES and figure in METRICS:
        return None
    return (f"expected a phase and a figure, e.g. {DEFAULT_METRIC!r} (phases {', '.join(PHASES)}; "
            f"figures {', '.join(METRICS)}), got {metric!r}")


@dataclass(frozen=True)
class Range:
    """One key's range in a search: numbers between ``low`` and ``high`` (whole numbers when
    both bounds are), on a log scale if asked; or a list of ``choices``."""

    low: float = 0.0
    high: float = 0.0
    log: bool = False
    integer: bool = False
    choices: tuple[Any, ...] = ()


@dataclass(frozen=True)
class SearchSpec:
    ranges: dict[str, Range]
    trials: int
    metric: str
    direction: str
    holdout_seeds: tuple[int, ...]
    sampler_seed: int


@dataclass(frozen=True)
class SpecScenario:
    """A scenario as the spec names it, with its text (runs parse it with their overrides)."""

    name: str
    text: str
    source: str


@dataclass(frozen=True)
class RunTask:
    """Everything one run needs, and nothing else: it travels to a worker process or a Ray node."""

    run_id: str
    world: SpecScenario
    prior: SpecScenario | None
    policy: str
    seed: int
    hours: dict[str, float]
    overrides: dict[str, Any]          # nested, as in the scenario file
    values: tuple[Any, ...]            # the varied keys' values, in the spec's key order


@dataclass(frozen=True)
class SweepSpec:
    source: str
    text: str
    name: str
    worlds: tuple[SpecScenario, ...]
    prior: SpecScenario | None
    policies: tuple[str, ...]
    seeds: tuple[int, ...]
    hours: dict[str, float] | None
    keys: tuple[str, ...]              # dotted scenario keys varied, in the spec's order
    grid: dict[str, tuple[Any, ...]]
    search: SearchSpec | None

    def override_source(self) -> OverrideSource:
        return OverrideSource(self.source, self.text, "search.ranges." if self.search else "grid.")

    def combinations(self) -> Iterator[tuple[Any, ...]]:
        """The grid's points, the first key varying slowest (one empty point without a grid)."""
        return itertools.product(*(self.grid[k] for k in self.keys)) if self.grid else iter([()])

    def tasks(self, values: tuple[Any, ...] | None = None,
              seeds: tuple[int, ...] | None = None) -> list[RunTask]:
        """The runs of one point (``values`` of the keys; ``()`` for the scenarios as written),
        or of every grid point; each validated, with its identity."""
        points = list(self.combinations()) if values is None else [values]
        keys = self.keys if values is None or values else ()
        out = []
        for point in points:
            overrides = nest(dict(zip(keys, point)))
            for world in self.worlds:
                told = self.prior or world
                try:
                    scenario = self.build(told, overrides)
                    world_digest = self.build(world, overrides).digest if self.prior else scenario.digest
                except ScenarioError as exc:
                    raise self.refused(keys, point, world, exc) from None
                hours = effective_hours(scenario, self.hours)
                for policy in self.policies:
                    for seed in seeds if seeds is not None else self.seeds:
                        out.append(RunTask(run_id(world_digest, None if self.prior is None else
                                                  scenario.digest, policy, seed, hours),
                                           world, self.prior, policy, seed, hours, overrides,
                                           tuple(point) if keys else ()))
        return out

    def refused(self, keys: tuple[str, ...], point: tuple[Any, ...], world: SpecScenario,
                exc: ScenarioError) -> ConfigFileError:
        """A point whose values the scenario refuses together (each alone was fine): at the
        spec's line of the first key, with the values and the scenario's own complaint."""
        where = ", ".join(f"{k} = {json.dumps(v)}" for k, v in zip(keys, point))
        checker = TomlChecker(self.text, self.source, ConfigFileError)
        return checker.fail(self.override_source().prefix + keys[0],  # type: ignore[return-value]
                            f"with {where}, scenario {world.name!r} is not valid: {exc}")

    def build(self, world: SpecScenario, overrides: dict[str, Any]) -> Scenario:
        return parse_scenario(world.text, world.source, overrides=overrides or None,
                              overrides_source=self.override_source())


def nest(flat: dict[str, Any]) -> dict[str, Any]:
    """``{"personality.explore.delta": 5}`` -> ``{"personality": {"explore": {"delta": 5}}}``."""
    out: dict[str, Any] = {}
    for key, value in flat.items():
        node = out
        *parents, last = key.split(".")
        for p in parents:
            node = node.setdefault(p, {})
        node[last] = value
    return out


def effective_hours(told: Scenario, hours: dict[str, float] | None) -> dict[str, float]:
    """The protocol's hours of each phase: the spec's, else the learner's personality's."""
    p = told.personality
    default = {"explore": p.explore.hours, "exploit": p.exploit.hours}
    return {phase: float((hours or {}).get(phase, default[phase])) for phase in PHASES}


def run_id(world_digest: str, prior_digest: str | None, policy: str, seed: int,
           hours: dict[str, float]) -> str:
    """A run is identified by its inputs alone: the world and what the learner is told (their
    digests cover every number, the overrides applied), the policy, the seed and the hours."""
    inputs = {"world": world_digest, "prior": prior_digest, "policy": policy, "seed": seed,
              "hours": hours}
    return hashlib.sha256(json.dumps(inputs, sort_keys=True).encode()).hexdigest()[:16]


def load_spec(path: str | Path) -> SweepSpec:
    path = Path(path)
    raw, text = read_toml(path, ConfigFileError, "sweep spec")
    return _Reader(text, str(path), path.parent).spec(raw, path.stem)


def _leaves(table: dict[str, Any], is_leaf: Any, prefix: str = "") -> Iterator[tuple[str, Any]]:
    for k, v in table.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict) and not is_leaf(v):
            yield from _leaves(v, is_leaf, key + ".")
        else:
            yield key, v


class _Reader(TomlChecker):
    def __init__(self, text: str, source: str, base: Path) -> None:
        super().__init__(text, source, ConfigFileError)
        self.text = text
        self.base = base

    def spec(self, raw: dict[str, Any], stem: str) -> SweepSpec:
        self.only(raw, "", {"sweep", "grid", "search"})
        s = self.table(raw, "sweep", "sweep")
        self.only(s, "sweep", {"name", "scenarios", "policies", "seeds", "prior", "hours"})
        name = self.string(s, "name", "sweep", default=stem)
        worlds = tuple(self.world(v, f"sweep.scenarios[{i}]")
                       for i, v in enumerate(self.strings(s, "scenarios", ["lab"])))
        policies = self.strings(s, "policies", ["oql"])
        for i, p in enumerate(policies):
            self.one_of(p, list(ALL_POLICIES), f"sweep.policies[{i}]", "policy")
        seeds = self.seed_list(s.get("seeds", 10), "sweep.seeds")
        prior = self.world(self.string(s, "prior", "sweep"), "sweep.prior") if "prior" in s else None
        hours = None
        if "hours" in s:
            h = self.table(s, "hours", "sweep.hours")
            self.only(h, "sweep.hours", set(PHASES))
            hours = {p: self.number(h, p, "sweep.hours", minimum=0.0) for p in h}
        if ("grid" in raw) == ("search" in raw):
            raise self.fail("", "expected either a [grid] table (values to sweep) or a [search] "
                                "table (ranges to search), not " + ("both" if "grid" in raw else "neither"))
        grid: dict[str, tuple[Any, ...]] = {}
        search = None
        if "grid" in raw:
            for key, values in _leaves(self.table(raw, "grid", "grid"), lambda v: False):
                if not isinstance(values, list) or not values:
                    raise self.fail(f"grid.{key}", f"expected a non-empty list of values, got {values!r}")
                grid[key] = tuple(values)
            if not grid:
                raise self.fail("grid", "expected at least one key to vary")
            keys = tuple(grid)
        else:
            search = self.search(self.table(raw, "search", "search"), seeds)
            keys = tuple(search.ranges)
        spec = SweepSpec(self.source, self.text, name, worlds, prior, tuple(policies), seeds, hours,
                         keys, grid, search)
        self.check_values(spec)
        return spec

    def strings(self, table: dict[str, Any], name: str, default: list[str]) -> list[str]:
        value = table.get(name, default)
        if not isinstance(value, list) or not value or not all(isinstance(v, str) for v in value):
            raise self.fail(f"sweep.{name}", f"expected a non-empty list of names, got {value!r}")
        return value

    def world(self, spec: str, key: str) -> SpecScenario:
        named = spec if not spec.endswith(".toml") or Path(spec).is_absolute() else str(self.base / spec)
        try:
            text, source = scenario_text(named)
        except ScenarioError as exc:          # a missing or unreadable scenario file: this line's
            raise self.fail(key, str(exc)) from None
        return SpecScenario(spec, text, source)

    def seed_list(self, value: Any, key: str) -> tuple[int, ...]:
        if isinstance(value, int) and not isinstance(value, bool) and value >= 1:
            return tuple(range(value))
        if (isinstance(value, list) and value and len(set(value)) == len(value)
                and all(isinstance(v, int) and not isinstance(v, bool) and v >= 0 for v in value)):
            return tuple(value)
        raise self.fail(key, f"expected a number of seeds >= 1 or a list of distinct seeds >= 0, "
                             f"got {value!r}")

    def search(self, t: dict[str, Any], seeds: tuple[int, ...]) -> SearchSpec:
        self.only(t, "search", {"trials", "metric", "direction", "holdout_seeds", "sampler_seed",
                                "ranges"})
        metric = self.string(t, "metric", "search", default=DEFAULT_METRIC)
        if (problem := metric_problem(metric)) is not None:
            raise self.fail("search.metric", problem)
        ranges: dict[str, Range] = {}
        for key, r in _leaves(self.table(t, "ranges", "search.ranges"),
                              lambda v: "low" in v or "high" in v or "choices" in v):
            ranges[key] = self.range(r, f"search.ranges.{key}")
        if not ranges:
            raise self.fail("search.ranges", "expected at least one key to search over")
        holdout = t.get("holdout_seeds", 20)
        if isinstance(holdout, int) and not isinstance(holdout, bool) and holdout >= 1:
            holdout_seeds = tuple(range(max(seeds) + 1, max(seeds) + 1 + holdout))
        else:
            holdout_seeds = self.seed_list(holdout, "search.holdout_seeds")
        if set(holdout_seeds) & set(seeds):
            raise self.fail("search.holdout_seeds", "the held-out seeds must not be seeds the search "
                            f"tunes on ({sorted(set(holdout_seeds) & set(seeds))[:5]} are both)")
        return SearchSpec(ranges, self.integer(t, "trials", "search", 40, minimum=1), metric,
                          self.choice(t, "direction", "search", ("maximize", "minimize"), "maximize"),
                          holdout_seeds, self.integer(t, "sampler_seed", "search", 0))

    def range(self, r: Any, key: str) -> Range:
        if not isinstance(r, dict):
            raise self.fail(key, f"expected {{ low = .., high = .. }} or {{ choices = [..] }}, got {r!r}")
        if "choices" in r:
            self.only(r, key, {"choices"})
            choices = r["choices"]
            if (not isinstance(choices, list) or not choices
                    or not all(isinstance(c, (bool, int, float, str)) for c in choices)):
                raise self.fail(key, f"expected a non-empty list of numbers, strings or booleans, "
                                     f"got {choices!r}")
            return Range(choices=tuple(r["choices"]))
        self.only(r, key, {"low", "high", "log"})
        low, high = self.number(r, "low", key), self.number(r, "high", key)
        log = self.boolean(r, "log", key, False)
        if not low < high:
            raise self.fail(key, f"expected low < high, got {low:g} and {high:g}")
        if log and low <= 0:
            raise self.fail(key, f"a log range needs low > 0, got {low:g}")
        integer = all(isinstance(r[b], int) for b in ("low", "high"))
        return Range(low, high, log, integer)

    def check_values(self, spec: SweepSpec) -> None:
        """Every value the sweep can give each key, on every scenario, before any run: a mistake
        is reported at its line of the spec, not in a worker an hour in. First each key's path
        alone: a drive, object, level or action it names that the scenario has not (a typo,
        ``grid.drives.thrist``) is said at that key, not as a combination the scenario refuses."""
        prefix = spec.override_source().prefix
        for world in spec.worlds:
            data = tomllib.loads(world.text)
            for key in spec.keys:
                if (problem := missing_entry(data, key)) is not None:
                    raise self.fail(prefix + key, f"scenario {world.name!r} {problem}")
        if spec.search is None:
            spec.tasks(seeds=spec.seeds[:1])           # every combination, validated
            return
        for key, r in spec.search.ranges.items():
            for value in r.choices or ((int(r.low), int(r.high)) if r.integer else (r.low, r.high)):
                others = {k: _sample(o) for k, o in spec.search.ranges.items() if k != key}
                values = tuple(value if k == key else others[k] for k in spec.keys)
                spec.tasks(values, seeds=spec.seeds[:1])


NAMED = ("drives", "objects", "levels", "actions")     # tables whose keys are the scenario's names


def missing_entry(data: dict[str, Any], key: str) -> str | None:
    """What of the scenario ``key``'s path names that is not there: a named entry (a drive, an
    object, a level, an action) or an element past the end of a list; None where the path
    leads into the scenario's entries (its last part, or an optional table, is the scenario
    loader's to check)."""
    node: Any = data
    path: list[str] = []
    for part in key_parts(key)[:-1]:
        if isinstance(part, int):
            if not isinstance(node, list) or part >= len(node):
                size = len(node) if isinstance(node, list) else 0
                return f"has {size} {'.'.join(path)} entries: no {'.'.join(path)}[{part}]"
            node = node[part]
            path[-1] = f"{path[-1]}[{part}]"
            continue
        if not isinstance(node, dict):
            return None
        if part not in node:
            if path and path[-1] in NAMED:
                return (f"has no {'.'.join([*path, part])} (its {path[-1]}: "
                        f"{', '.join(sorted(node)) or 'none'})")
            return None
        node = node[part]
        path.append(part)
    return None


def _sample(r: Range) -> Any:
    """A value inside a range, to validate another key's bounds beside."""
    if r.choices:
        return r.choices[0]
    return int(r.low) if r.integer else r.low
