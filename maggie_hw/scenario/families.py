"""Families of scenarios for worlds with many objects: the lab plus N more.

    distractors   N lamps (``off``/``on``, ``switch_on_K`` and ``switch_off_K`` of 10 s each)
                  that change nothing any drive or stimulus depends on
    docks         N more docking stations, each its own ``charge_K`` (a drive of 20-70 s,
                  then charging at 1.5-3 %/min until full) and ``remain_K``; every skill
                  that moves the base unplugs whichever dock it was at. They matter: where
                  to charge is part of the robot's choice

Both start from the bundled lab and come out as scenario TOML, which the loader validates
like any other file (``maggie scenario generate`` writes it). They are worlds to simulate:
the lab's boards sense no lamp, and tell no dock from another, so they carry no ``[wiring]``.
"""

from __future__ import annotations

import copy
import tomllib
from importlib import resources
from typing import Any

import tomli_w

from maggie_hw.errors import ConfigError
from maggie_hw.scenario.loader import parse_scenario

FAMILIES = ("distractors", "docks")
MAX_COUNT = 100_000


def generate(family: str, count: int) -> str:
    """The TOML text of the lab with ``count`` objects of ``family`` added."""
    if family not in FAMILIES:
        raise ConfigError(f"unknown scenario family {family!r} (expected one of {', '.join(FAMILIES)})")
    if not 0 <= count <= MAX_COUNT:
        raise ConfigError(f"count {count}: expected a whole number from 0 to {MAX_COUNT}")
    base = tomllib.loads((resources.files("maggie_hw") / "scenarios" / "lab.toml").read_text())
    raw = copy.deepcopy(base)
    raw["scenario"]["name"] = f"lab_{family}_{count}"
    raw.pop("wiring", None)
    (_add_distractors if family == "distractors" else _add_docks)(raw, count)
    text = (f"# The bundled lab with {count} {family}: maggie scenario generate --family {family} "
            f"--count {count}\n\n" + tomli_w.dumps(raw))
    parse_scenario(text, source=f"<{family} {count}>")          # what we write must load
    return text


def _add_distractors(raw: dict[str, Any], count: int) -> None:
    raw["scenario"]["description"] = f"Maggie's lab and {count} lamps that matter to nothing"
    for k in range(1, count + 1):
        raw["objects"][f"lamp{k}"] = {
            "states": ["off", "on"], "initial": "off",
            "actions": {f"switch_on_{k}": {"from": ["off"], "duration_s": 10, "to": "on"},
                        f"switch_off_{k}": {"from": ["on"], "duration_s": 10, "to": "off"}}}


def dock_numbers(k: int) -> tuple[float, float]:
    """(the drive to dock K in s, its charging rate in %/min): some near and slow, some far
    and fast."""
    return 20.0 + 10.0 * (k % 6), 1.5 + 0.5 * (k % 4)


def _add_docks(raw: dict[str, Any], count: int) -> None:
    raw["scenario"]["description"] = f"Maggie's lab with {count} more docking stations"
    names = [f"dock{k}" for k in range(1, count + 1)]
    objects = raw["objects"]
    unplug_all = {n: "unplugged" for n in names}
    for obj, action in (("player", "go_to_player"), ("music", "dance"), ("dock", "charge")):
        objects[obj]["actions"][action].setdefault("collateral", {}).update(unplug_all)
    battery = raw["levels"]["battery"]
    for k, name in enumerate(names, start=1):
        drive_s, rate = dock_numbers(k)
        objects[name] = {
            "states": ["unplugged", "plugged"], "initial": "unplugged",
            "actions": {
                f"charge_{k}": {"from": ["unplugged"], "duration_s": drive_s,
                                "level_rates": {"battery": -3.0}, "to": "plugged",
                                "collateral": {"player": "far", "dock": "unplugged",
                                               **{n: "unplugged" for n in names if n != name}},
                                "until": {"level": "battery", "at_least": 100.0}},
                f"remain_{k}": {"from": ["plugged"], "duration_s": 60}}}
        battery["rates"].append({"when": {name: "plugged"}, "rate_per_minute": rate})
        raw["stimuli"].append({"motivation": "survival", "when": {name: "plugged"}, "value": 2.0})
