"""The sections of a scenario file that make the robot's body and its world's continuous
side: the drives (grown, or read off a level), the external stimuli, the levels with their
rates, depletion, reading and fade, and the spontaneous events.
"""

from __future__ import annotations

from typing import Any

from maggie_hw.scenario.file_refs import FileRefs
from maggie_hw.scenario.model import (
    DepletionSpec,
    DriveSpec,
    EventSpec,
    LevelRate,
    LevelSpec,
    Reading,
    SensedSpec,
    StimulusSpec,
)

MIN_EVENT_MEAN_S = 1.0
MIN_READING_PERIOD_S = 0.05     # s: a board that reports faster is not read reading by reading


class BodySections(FileRefs):
    """Reads the drives, stimuli, levels and events of a scenario file."""

    def drives(self, table: dict[str, Any], motivations: list[str]) -> list[DriveSpec]:
        if not table:
            raise self.fail("drives", "expected at least one drive")
        out = []
        for dname, d in table.items():
            key = f"drives.{dname}"
            self.ident(dname, key)
            if not isinstance(d, dict):
                raise self.fail(key, "expected a table")
            self.only(d, key, {"motivation", "weight", "saturation", "growth_per_minute",
                               "satisfaction_s", "sensed", "initial"})
            motivation = self.one_of(d.get("motivation"), motivations, key + ".motivation",
                                     "motivation (from motivations.order)")
            saturation = self.number(d, "saturation", key, positive=True)
            sensed = None
            if "sensed" in d:
                s = d["sensed"]
                if not isinstance(s, dict):
                    raise self.fail(key + ".sensed", "expected { level = ..., gain = ..., reference = ... }")
                self.only(s, key + ".sensed", {"level", "gain", "reference"})
                sensed = SensedSpec(self.level_ref(s.get("level"), key + ".sensed.level"),
                                    self.number(s, "gain", key + ".sensed", positive=True),
                                    self.number(s, "reference", key + ".sensed"))
                if "growth_per_minute" in d:
                    raise self.fail(key + ".growth_per_minute", "a sensed drive does not grow by itself")
                growth = 0.0
            else:
                growth = self.number(d, "growth_per_minute", key, minimum=0.0) / 60.0
            out.append(DriveSpec(
                name=dname, motivation=motivation,
                weight=self.number(d, "weight", key, minimum=0.0),
                saturation=saturation, growth_per_s=growth,
                satisfaction_s=self.number(d, "satisfaction_s", key, default=0.0, minimum=0.0),
                sensed=sensed,
                initial=self.number(d, "initial", key, default=0.0, minimum=0.0)))
        return out

    def stimuli(self, items: Any, motivations: list[str]) -> list[StimulusSpec]:
        if not isinstance(items, list):
            raise self.fail("stimuli", "expected an array of [[stimuli]] tables")
        out = []
        for i, s in enumerate(items):
            key = f"stimuli[{i}]"
            if not isinstance(s, dict):
                raise self.fail(key, "expected a table")
            self.only(s, key, {"motivation", "when", "value"})
            out.append(StimulusSpec(
                self.one_of(s.get("motivation"), motivations, key + ".motivation", "motivation"),
                self.condition(s.get("when"), key + ".when"),
                self.number(s, "value", key)))
        return out

    def levels(self, table: dict[str, Any]) -> list[LevelSpec]:
        out = []
        for lname, lv in table.items():
            key = f"levels.{lname}"
            if not isinstance(lv, dict):
                raise self.fail(key, "expected a table")
            self.only(lv, key, {"initial", "min", "max", "rate_per_minute", "rates", "depletion",
                                "reading", "fade_per_cycle"})
            lo = self.number(lv, "min", key)
            hi = self.number(lv, "max", key)
            if hi <= lo:
                raise self.fail(key + ".max", f"expected max > min ({lo:g}), got {hi:g}")
            initial = self.number(lv, "initial", key)
            if not lo <= initial <= hi:
                raise self.fail(key + ".initial", f"expected a value in [{lo:g}, {hi:g}], got {initial:g}")
            rates = []
            rates_raw = lv.get("rates", [])
            if not isinstance(rates_raw, list):
                raise self.fail(key + ".rates", "expected a list of { when = {...}, rate_per_minute = ... }")
            for i, r in enumerate(rates_raw):
                rkey = f"{key}.rates[{i}]"
                if not isinstance(r, dict):
                    raise self.fail(rkey, "expected a table")
                self.only(r, rkey, {"when", "rate_per_minute"})
                rates.append(LevelRate(self.condition(r.get("when"), rkey + ".when"),
                                       self.number(r, "rate_per_minute", rkey) / 60.0))
            depletion = None
            if "depletion" in lv:
                d = lv["depletion"]
                dkey = key + ".depletion"
                if not isinstance(d, dict):
                    raise self.fail(dkey, "expected a table")
                self.only(d, dkey, {"unless", "set", "inactive_s"})
                depletion = DepletionSpec(self.condition(d.get("unless"), dkey + ".unless"),
                                          self.transitions(d.get("set"), dkey + ".set"),
                                          self.number(d, "inactive_s", dkey, default=0.0, minimum=0.0))
            reading = None
            if "reading" in lv:
                r = self.table(lv, "reading", key + ".reading")
                rkey = key + ".reading"
                self.only(r, rkey, {"noise", "resolution", "period_s"})
                reading = Reading(noise=self.number(r, "noise", rkey, default=0.0, minimum=0.0),
                                  resolution=self.number(r, "resolution", rkey, default=0.0, minimum=0.0,
                                                         maximum=(hi - lo) / 2),
                                  period_s=self.number(r, "period_s", rkey, default=Reading.period_s,
                                                       minimum=MIN_READING_PERIOD_S))
            out.append(LevelSpec(lname, initial, lo, hi,
                                 self.number(lv, "rate_per_minute", key, default=0.0) / 60.0,
                                 tuple(rates), depletion, reading,
                                 self.number(lv, "fade_per_cycle", key, default=0.0, minimum=0.0,
                                             maximum=0.5)))
        return out

    def events(self, items: Any) -> list[EventSpec]:
        if not isinstance(items, list):
            raise self.fail("events", "expected an array of [[events]] tables")
        out = []
        for i, e in enumerate(items):
            key = f"events[{i}]"
            if not isinstance(e, dict):
                raise self.fail(key, "expected a table")
            self.only(e, key, {"name", "while", "mean_s", "set"})
            out.append(EventSpec(self.ident(e.get("name"), key + ".name"),
                                 self.condition(e.get("while"), key + ".while"),
                                 self.number(e, "mean_s", key, minimum=MIN_EVENT_MEAN_S),
                                 self.transitions(e.get("set"), key + ".set")))
        return out
