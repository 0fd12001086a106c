"""A scenario's ``[personality]``: how the robot learns — the discount, the initial
Q-values, the explore and exploit phases' schedules, and ``model-based``'s settings — every
key checked against the defaults' fields.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import fields
from typing import Any

from maggie_hw.scenario.model import (
    ExploitPersonality,
    ExplorePersonality,
    ModelBasedPersonality,
    Personality,
)
from maggie_hw.tomlfile import TomlChecker


def read_personality(check: TomlChecker, p: dict[str, Any]) -> Personality:
    """The ``[personality]`` table (a scenario's, or a configuration's over it), every key
    checked by ``check`` — the scenario's reader, whose errors name an override's own file
    and line."""
    check.only(p, "personality", {"gamma", "initial_q", "temperature_floor", "explore", "exploit",
                                 "model_based"})
    gamma = check.number(p, "gamma", "personality", default=Personality.gamma, minimum=0.0)
    if gamma >= 1.0:
        raise check.fail("personality.gamma", f"expected 0 <= gamma < 1, got {gamma:g}")

    def section(name: str, cls: type, read: Callable[[str, dict[str, Any]], dict[str, Any]]) -> Any:
        t = check.table(p, name, f"personality.{name}", required=False)
        check.only(t, f"personality.{name}", {f.name for f in fields(cls)})
        return cls(**read(f"personality.{name}", t))

    def explore(key: str, t: dict[str, Any]) -> dict[str, Any]:
        d = ExplorePersonality()
        out = dict(hours=check.number(t, "hours", key, default=d.hours, minimum=0.0),
                   delta=check.number(t, "delta", key, default=d.delta, positive=True),
                   alpha=check.number(t, "alpha", key, default=d.alpha, positive=True),
                   alpha_hold_updates=check.integer(t, "alpha_hold_updates", key, d.alpha_hold_updates),
                   alpha_final=check.number(t, "alpha_final", key, default=d.alpha_final, positive=True),
                   alpha_final_update=check.integer(t, "alpha_final_update", key, d.alpha_final_update))
        if out["alpha"] > 1 or out["alpha_final"] > 1:
            raise check.fail(key + ".alpha", "learning rates must be in (0, 1]")
        if out["alpha_final_update"] < out["alpha_hold_updates"]:
            raise check.fail(key + ".alpha_final_update", "must be >= alpha_hold_updates")
        return out

    def exploit(key: str, t: dict[str, Any]) -> dict[str, Any]:
        d = ExploitPersonality()
        out = dict(hours=check.number(t, "hours", key, default=d.hours, minimum=0.0),
                   alpha=check.number(t, "alpha", key, default=d.alpha, minimum=0.0),
                   temperature=check.number(t, "temperature", key, default=d.temperature, positive=True))
        if out["alpha"] > 1:
            raise check.fail(key + ".alpha", "learning rates must be in [0, 1]")
        return out

    def model_based(key: str, t: dict[str, Any]) -> dict[str, Any]:
        d = ModelBasedPersonality()
        out = dict(
            replan_every=check.integer(t, "replan_every", key, d.replan_every, minimum=1),
            replan_tolerance=check.number(t, "replan_tolerance", key, default=d.replan_tolerance,
                                         minimum=0.0),
            prior_strength=check.number(t, "prior_strength", key, default=d.prior_strength,
                                       positive=True),
            explore_tries=check.integer(t, "explore_tries", key, d.explore_tries),
            plan_rounds=check.integer(t, "plan_rounds", key, d.plan_rounds, minimum=1),
            plan_decisions=check.integer(t, "plan_decisions", key, d.plan_decisions, minimum=100),
            plan_decisions_per_action=check.integer(t, "plan_decisions_per_action", key,
                                                   d.plan_decisions_per_action, minimum=0),
            plan_epsilon=check.number(t, "plan_epsilon", key, default=d.plan_epsilon, minimum=0.0,
                                     maximum=1.0),
            plan_check_hours=check.number(t, "plan_check_hours", key, default=d.plan_check_hours,
                                         minimum=0.0),
            plan_check_runs=check.integer(t, "plan_check_runs", key, d.plan_check_runs),
            half_lives_h=check.numbers(t, "half_lives_h", key, d.half_lives_h, positive=True),
            wellbeing_weight=check.number(t, "wellbeing_weight", key, default=d.wellbeing_weight,
                                         minimum=0.0),
            level_bins=check.integer(t, "level_bins", key, d.level_bins, minimum=1),
            change_z=check.number(t, "change_z", key, default=d.change_z, minimum=0.0),
            change_window_h=check.number(t, "change_window_h", key, default=d.change_window_h,
                                        positive=True),
            change_min=check.number(t, "change_min", key, default=d.change_min, minimum=0.0,
                                    maximum=1.0),
            change_together=check.integer(t, "change_together", key, d.change_together),
            plan_worlds=check.integer(t, "plan_worlds", key, d.plan_worlds, minimum=1),
            readings_horizon_h=check.number(t, "readings_horizon_h", key, default=d.readings_horizon_h,
                                           minimum=0.0),
            memory_h=check.number(t, "memory_h", key, default=d.memory_h, minimum=0.0))
        return out

    return Personality(
        gamma=gamma,
        initial_q=check.number(p, "initial_q", "personality", default=Personality.initial_q),
        temperature_floor=check.number(p, "temperature_floor", "personality",
                                      default=Personality.temperature_floor, positive=True),
        explore=section("explore", ExplorePersonality, explore),
        exploit=section("exploit", ExploitPersonality, exploit),
        model_based=section("model_based", ModelBasedPersonality, model_based))
