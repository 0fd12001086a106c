"""Scenarios: the robot's world as validated data (see ``maggie_hw/scenarios/lab.toml``)."""

from maggie_hw.scenario.loader import (
    OverrideSource,
    bundled_scenarios,
    load_scenario,
    parse_scenario,
    scenario_text,
)
from maggie_hw.scenario.model import Scenario, StateVector

__all__ = ["OverrideSource", "Scenario", "StateVector", "bundled_scenarios", "load_scenario",
           "parse_scenario", "scenario_text"]
