"""Load a scenario TOML file, validate every key, and build the index-based model.

Validation is strict: an unknown key, a state no object has, an action on a missing
object or a negative rate is an error naming the file, the key (and its line when it can
be found) and what was expected. Nothing is silently defaulted except documented
optional keys.
"""

from __future__ import annotations

import copy
import hashlib
import json
import math
import re
from dataclasses import dataclass, replace
from importlib import resources
from pathlib import Path
from typing import Any

from maggie_hw.errors import ConfigFileError, ScenarioError
from maggie_hw.scenario.body_sections import BodySections
from maggie_hw.scenario.model import (
    DURATION_LAWS,
    NO_VARIATION,
    ActionSpec,
    Condition,
    DriftSpec,
    LevelTarget,
    ObjectSpec,
    Outcome,
    Scenario,
    Variation,
)
from maggie_hw.scenario.perceivable import broken_promise
from maggie_hw.scenario.personality_section import read_personality
from maggie_hw.scenario.structure import structure
from maggie_hw.scenario.wiring_section import WiringSection
from maggie_hw.tomlfile import TomlChecker, got, parse_toml, read_toml

DEFAULT_SCENARIO = "lab"
# s: faster spontaneous events are not a robot's world, and would make the simulator crawl
# what a drift may change: the world's numbers, never the robot's personality or structure
DRIFT_ROOTS = ("levels", "objects", "events", "drives")
_PATH = re.compile(r"([^.\[\]]+)|\[(\d+)\]")


def bundled_scenarios() -> list[str]:
    """Names of the scenarios shipped inside the package."""
    root = resources.files("maggie_hw") / "scenarios"
    return sorted(p.name[:-5] for p in root.iterdir() if p.name.endswith(".toml"))


def scenario_text(spec: str | Path | None = None) -> tuple[str, str]:
    """(TOML text, its source name) of a bundled scenario or a file, unparsed."""
    if spec is None:
        spec = DEFAULT_SCENARIO
    path = Path(spec)
    if path.suffix != ".toml" and str(spec) in bundled_scenarios():
        res = resources.files("maggie_hw") / "scenarios" / f"{spec}.toml"
        return res.read_text(encoding="utf-8"), f"<bundled {spec}.toml>"
    _, text = read_toml(path, ScenarioError,
                        "scenario file (bundled: " + ", ".join(bundled_scenarios()) + ")")
    return text, str(path)


@dataclass(frozen=True)
class OverrideSource:
    """Where overrides of a scenario's keys were written, so a mistake in one is reported at
    its own line: the file's path and text, and the table the scenario's keys sit under there
    (a service configuration writes ``[personality]`` at its top, a sweep spec under ``grid``)."""

    path: str
    text: str
    prefix: str = ""


def load_scenario(spec: str | Path | None = None, personality: dict[str, Any] | None = None,
                  personality_source: tuple[str, str] | None = None,
                  overrides: dict[str, Any] | None = None,
                  overrides_source: OverrideSource | None = None) -> Scenario:
    """Load a scenario by bundled name (``"lab"``) or by path to a TOML file.

    ``personality`` overrides keys of the scenario's ``[personality]`` table (a service
    configuration does this), ``overrides`` any of its keys (a nested table, as in the file);
    the result is validated like the file itself, and a mistake in an override is reported at
    its line of ``personality_source`` (path, text) or ``overrides_source``."""
    text, source = scenario_text(spec)
    return parse_scenario(text, source, personality, personality_source, overrides, overrides_source)


def _merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for k, v in over.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def parse_scenario(text: str, source: str = "<string>", personality: dict[str, Any] | None = None,
                   personality_source: tuple[str, str] | None = None,
                   overrides: dict[str, Any] | None = None,
                   overrides_source: OverrideSource | None = None) -> Scenario:
    """Parse and validate scenario TOML ``text``; ``source`` names it in errors."""
    if personality:
        path, over_text = personality_source or ("the configuration", "")
        overrides = _merge(overrides or {}, {"personality": personality})
        overrides_source = OverrideSource(path, over_text)
    raw = parse_toml(text, source, ScenarioError)
    over = None
    if overrides:
        raw = _merge(raw, overrides)
        where = overrides_source or OverrideSource("the overrides", "")
        over = (overrides, where.prefix, TomlChecker(where.text, where.path, ConfigFileError))
    return _Builder(raw, text, source, over).build()


class _Builder(BodySections, WiringSection):
    """Walks the raw TOML tree once, checking each key as it is read."""








    # -- the sections ----------------------------------------------------------------
    def build(self) -> Scenario:
        raw = self.raw
        self.only(raw, "", {"scenario", "wellbeing", "motivations", "drives", "stimuli",
                            "levels", "events", "objects", "personality", "drift", "wiring"})
        head = self.table(raw, "scenario", "scenario")
        self.only(head, "scenario", {"name", "description"})
        name = self.ident(head.get("name"), "scenario.name")
        description = self.string(head, "description", "scenario", default="")

        wb = self.table(raw, "wellbeing", "wellbeing")
        self.only(wb, "wellbeing", {"ideal", "secure"})
        ideal = self.number(wb, "ideal", "wellbeing")
        secure = self.number(wb, "secure", "wellbeing")

        mot = self.table(raw, "motivations", "motivations")
        self.only(mot, "motivations", {"activation", "order"})
        activation = self.number(mot, "activation", "motivations", minimum=0.0)
        order = mot.get("order")
        if not isinstance(order, list) or not order:
            raise self.fail("motivations.order", "expected a non-empty list of motivation names")
        motivations = [self.ident(m, "motivations.order") for m in order]
        if len(set(motivations)) != len(motivations) or "none" in motivations:
            raise self.fail("motivations.order", "names must be distinct and not 'none'")

        objects_raw = self.table(raw, "objects", "objects")
        if not objects_raw:
            raise self.fail("objects", "expected at least one object")
        for oname, otable in objects_raw.items():
            key = f"objects.{oname}"
            self.ident(oname, key)
            if not isinstance(otable, dict):
                raise self.fail(key, "expected a table")
            states = otable.get("states")
            if not isinstance(states, list) or not states:
                raise self.fail(key + ".states", "expected a non-empty list of state names")
            states = [self.ident(s, key + ".states") for s in states]
            if len(set(states)) != len(states):
                raise self.fail(key + ".states", "state names must be distinct")
            self.object_names.append(oname)
            self.object_states.append(tuple(states))

        levels_raw = self.table(raw, "levels", "levels", required=False)
        self.level_names = [self.ident(n, f"levels.{n}") for n in levels_raw]
        self.drive_names = list(self.table(raw, "drives", "drives"))
        drives = self.drives(self.table(raw, "drives", "drives"), motivations)
        actions, objects = self.objects(objects_raw)
        stimuli = self.stimuli(raw.get("stimuli", []), motivations)
        levels = self.levels(levels_raw)
        events = self.events(raw.get("events", []))
        personality = read_personality(self, self.table(raw, "personality", "personality", required=False))

        for a in actions:
            for d in a.satisfies:
                if drives[d].sensed is not None:
                    raise self.fail(f"objects.{self.object_names[a.obj]}.actions.{a.name}.satisfies",
                                    f"drive {drives[d].name!r} is sensed from a level; it is satisfied "
                                    "by changing that level, not directly")
        linked = [d.motivation for d in drives]
        for i, m in enumerate(motivations):
            if linked.count(i) != 1:
                raise self.fail("motivations.order", f"motivation {m!r} must be linked to exactly one "
                                f"drive (eq 12), found {linked.count(i)}")
        # the world and the robot's mind, not how its boards carry them: a saved table or a
        # state stays the world's whatever its wiring
        world = {k: v for k, v in raw.items() if k != "wiring"}
        digest = hashlib.sha256(json.dumps(world, sort_keys=True, default=str).encode()).hexdigest()
        wiring = (self.wiring(self.table(raw, "wiring", "wiring"), actions, objects)
                  if "wiring" in raw else None)
        scenario = Scenario(name=name, description=description, source=self.source, digest=digest,
                            objects=tuple(objects), actions=tuple(actions), drives=tuple(drives),
                            motivations=tuple(motivations), activation=activation,
                            stimuli=tuple(stimuli), levels=tuple(levels), events=tuple(events),
                            wellbeing_ideal=ideal, secure=secure, personality=personality,
                            wiring=wiring)
        drift = self.drift(raw.get("drift", []), scenario)
        failing = {a.index for d in drift for a in d.numbers.actions if a.variation.failure_probability > 0}
        broken = broken_promise(scenario, failing)
        if broken is not None:
            raise self.fail(f"objects.{broken[0]}.seen_with", broken[1])
        if drift:
            scenario = replace(scenario, drift=drift)
        return scenario

    def drift(self, items: Any, base: Scenario) -> tuple[DriftSpec, ...]:
        """The ``[[drift]]`` blocks: each sets some of the world's numbers from an hour on."""
        if not isinstance(items, list):
            raise self.fail("drift", "expected an array of [[drift]] tables")
        out: list[DriftSpec] = []
        numbers = {k: v for k, v in self.raw.items() if k not in ("drift", "wiring")}
        last = -math.inf
        for i, d in enumerate(items):
            key = f"drift[{i}]"
            if not isinstance(d, dict):
                raise self.fail(key, "expected a table")
            self.only(d, key, {"at_hours", "set"})
            at = self.number(d, "at_hours", key, positive=True)
            if at <= last:
                raise self.fail(key + ".at_hours", f"expected the drifts in time order, after {last:g} h")
            last = at
            changes = self.table(d, "set", key + ".set")
            if not changes:
                raise self.fail(key + ".set", "expected at least one \"key.path\" = number")
            numbers = copy.deepcopy(numbers)
            for path, value in changes.items():
                self._set_number(numbers, path, value, f"{key}.set")
            try:
                drifted = _Builder(numbers, self.text, self.source).build()
            except ScenarioError as exc:
                raise self.fail(key + ".set", f"{exc.key}: {exc.detail}" if exc.key else exc.detail) from None
            if structure(drifted) != structure(base):
                raise self.fail(key + ".set", "a drift changes numbers only, not the world's structure")
            out.append(DriftSpec(at * 3600.0, drifted))
        return tuple(out)

    def _set_number(self, tree: dict[str, Any], path: Any, value: Any, key: str) -> None:
        parts = [m.group(1) if m.group(1) is not None else int(m.group(2)) for m in _PATH.finditer(path)]
        if not parts or parts[0] not in DRIFT_ROOTS:
            raise self.fail(key, f"{path!r}: a drift sets numbers under {', '.join(DRIFT_ROOTS)}")
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise self.fail(key, f"{path!r}: expected a number, {got(value)}")
        node: Any = tree
        for part, nxt in zip(parts[:-1], parts[1:]):
            if isinstance(part, int):
                if not isinstance(node, list) or not 0 <= part < len(node):
                    raise self.fail(key, f"{path!r}: no element [{part}]")
                node = node[part]
            else:
                if not isinstance(node, dict):
                    raise self.fail(key, f"{path!r}: {part!r} is not in a table")
                node = node.setdefault(part, [] if isinstance(nxt, int) else {})
        last = parts[-1]
        if not isinstance(node, dict) or isinstance(last, int):
            raise self.fail(key, f"{path!r}: does not name a number")
        if isinstance(node.get(last), (dict, list)):
            raise self.fail(key, f"{path!r}: names a table, not a number")
        node[last] = value

    def objects(self, table: dict[str, Any]) -> tuple[list[ActionSpec], list[ObjectSpec]]:
        actions: list[ActionSpec] = []
        objects: list[ObjectSpec] = []
        seen: dict[str, str] = {}
        for oi, (oname, otable) in enumerate(table.items()):
            key = f"objects.{oname}"
            self.only(otable, key, {"states", "initial", "actions", "seen_with"})
            states = list(self.object_states[oi])
            initial = self.state_ref(oi, otable.get("initial", states[0]), key + ".initial")
            seen_raw = self.table(otable, "seen_with", key + ".seen_with", required=False)
            seen_with = []
            for sname, cond in seen_raw.items():
                skey = f"{key}.seen_with.{sname}"
                state = self.state_ref(oi, sname, skey)
                condition = self.condition(cond, skey)
                if not condition.terms or any(obj == oi for obj, _ in condition.terms):
                    raise self.fail(skey, "expected { other_object = state(s) }: how the robot tells "
                                          f"{oname} {sname!r} apart is by another object's state")
                seen_with.append((state, condition))
            local: list[int] = []
            for aname, a in self.table(otable, "actions", key + ".actions", required=False).items():
                akey = f"{key}.actions.{aname}"
                self.ident(aname, akey)
                if aname in seen:
                    raise self.fail(akey, f"action name already used by object {seen[aname]!r}; "
                                          "action names must be unique in a scenario")
                seen[aname] = oname
                actions.append(self.action(a, akey, aname, len(actions), oi, len(local)))
                local.append(len(actions) - 1)
            objects.append(ObjectSpec(oname, tuple(states), initial, tuple(local), tuple(seen_with)))
        if not actions:
            raise self.fail("objects", "expected at least one action on some object")
        if all(a.duration_s == 0 and a.until is None for a in actions):
            raise self.fail("objects", "every action takes 0 s: robot time would stand still "
                                       "(give some action a duration_s > 0)")
        return actions, objects

    def action(self, a: Any, key: str, name: str, index: int, obj: int, local: int) -> ActionSpec:
        if not isinstance(a, dict):
            raise self.fail(key, "expected a table")
        self.only(a, key, {"from", "duration_s", "to", "collateral", "level_rates",
                           "succeeds_if", "satisfies", "until", "variation"})
        if "from" not in a:
            raise self.fail(key + ".from", "missing: the states of its object in which it is feasible")
        from_states = self.state_list(obj, a["from"], key + ".from")
        outcomes: list[Outcome] = []
        to = a.get("to")
        if isinstance(to, str):
            outcomes.append(Outcome(Condition(), self.state_ref(obj, to, key + ".to")))
        elif isinstance(to, list):
            for i, branch in enumerate(to):
                bkey = f"{key}.to[{i}]"
                if not isinstance(branch, dict) or "state" not in branch:
                    raise self.fail(bkey, "expected { when = {...}, state = ... } (when optional)")
                self.only(branch, bkey, {"when", "state"})
                outcomes.append(Outcome(self.condition(branch.get("when"), bkey + ".when"),
                                        self.state_ref(obj, branch["state"], bkey + ".state")))
            if not outcomes or outcomes[-1].when.terms:
                raise self.fail(key + ".to", "the last branch must have no 'when' (the default result)")
        elif to is not None:
            raise self.fail(key + ".to", "expected a state name or a list of { when, state } branches")
        rates_raw = a.get("level_rates", {})
        if not isinstance(rates_raw, dict):
            raise self.fail(key + ".level_rates", "expected a table of level = rate per minute")
        rates = tuple((self.level_ref(ln, f"{key}.level_rates.{ln}"),
                       self.number(rates_raw, ln, key + ".level_rates") / 60.0) for ln in rates_raw)
        satisfies_raw = a.get("satisfies", [])
        if not isinstance(satisfies_raw, list):
            raise self.fail(key + ".satisfies", "expected a list of drive names")
        satisfies = tuple(self.one_of(d, self.drive_names, key + ".satisfies", "drive")
                          for d in satisfies_raw)
        until = None
        if "until" in a:
            u = a["until"]
            if not isinstance(u, dict):
                raise self.fail(key + ".until", "expected { level = ..., at_least = ... }")
            self.only(u, key + ".until", {"level", "at_least"})
            until = LevelTarget(self.level_ref(u.get("level"), key + ".until.level"),
                                self.number(u, "at_least", key + ".until"))
        return ActionSpec(
            name=name, index=index, obj=obj, local=local, from_states=from_states,
            duration_s=self.number(a, "duration_s", key, minimum=0.0),
            outcomes=tuple(outcomes),
            collateral=self.transitions(a.get("collateral"), key + ".collateral"),
            level_rates=rates,
            succeeds_if=self.condition(a.get("succeeds_if"), key + ".succeeds_if"),
            satisfies=satisfies, until=until,
            variation=self.variation(self.table(a, "variation", key + ".variation", required=False),
                                     key + ".variation"))

    def variation(self, v: dict[str, Any], key: str) -> Variation:
        if not v:
            return NO_VARIATION
        self.only(v, key, {"spread", "law", "failure_probability", "rate_spread", "failure_s"})
        law = self.choice(v, "law", key, DURATION_LAWS, NO_VARIATION.law)
        # a uniform law of mean 1 stays positive up to a coefficient of variation of 1/sqrt(3)
        spread = self.number(v, "spread", key, default=0.0, minimum=0.0,
                             maximum=1 / math.sqrt(3) if law == "uniform" else 2.0)
        return Variation(spread=spread, law=law,
                         failure_probability=self.number(v, "failure_probability", key, default=0.0,
                                                         minimum=0.0, maximum=0.99),
                         rate_spread=self.number(v, "rate_spread", key, default=0.0, minimum=0.0,
                                                 maximum=2.0),
                         failure_s=self.number(v, "failure_s", key, minimum=0.0)
                         if "failure_s" in v else None)




