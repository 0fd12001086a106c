"""Worlds of the lab's structure whose numbers are drawn at random: what a claim about the
estimator is tried on, beyond the worlds it was tuned on."""

from __future__ import annotations

import tomllib
from importlib import resources

import numpy as np
import tomli_w


def random_lab(seed: int, imperfect: bool = True) -> str:
    """The TOML of the lab with its numbers drawn from ``seed`` (and, ``imperfect``, a noisy
    gauge and skills that vary and fail)."""
    rng = np.random.default_rng([20261218, seed])
    raw = tomllib.loads((resources.files("maggie_hw") / "scenarios" / "lab.toml").read_text())

    def u(lo: float, hi: float, digits: int = 2) -> float:
        return round(float(rng.uniform(lo, hi)), digits)

    raw["scenario"]["name"] = f"lab_random_{seed}"
    raw["scenario"]["description"] = f"the lab with numbers drawn at random (seed {seed})"
    d = raw["drives"]
    d["boredom"]["growth_per_minute"] = u(3.0, 5.0)
    d["calm"]["growth_per_minute"] = u(1.5, 3.0)
    d["boredom"]["satisfaction_s"] = u(200, 400, 0)
    d["calm"]["satisfaction_s"] = u(400, 800, 0)
    battery = raw["levels"]["battery"]
    battery["rate_per_minute"] = -u(1.0, 2.0)
    battery["rates"][0]["rate_per_minute"] = u(1.5, 3.0)
    raw["events"][0]["mean_s"] = u(600, 1800, 0)
    acts = {name: spec for o in raw["objects"].values() for name, spec in o.get("actions", {}).items()}
    acts["go_to_player"]["duration_s"] = u(20, 45, 1)
    acts["play"]["duration_s"] = u(3, 8, 1)
    acts["stop"]["duration_s"] = u(3, 8, 1)
    acts["idle"]["duration_s"] = u(8, 15, 1)
    acts["dance"]["duration_s"] = u(40, 100, 1)
    acts["charge"]["duration_s"] = u(20, 45, 1)
    acts["remain"]["duration_s"] = u(45, 90, 1)
    for name in ("go_to_player", "dance", "charge"):
        acts[name]["level_rates"]["battery"] = -u(2.5, 4.5)
    if imperfect:
        battery["reading"] = {"noise": u(0.1, 0.5), "resolution": 0.1, "period_s": 1.0}
        acts["go_to_player"]["variation"] = {"spread": u(0.05, 0.2), "failure_probability": u(0.0, 0.05, 3)}
        # a missed IR code is noticed at the skill's deadline, 10 s after its length
        acts["play"]["variation"] = {"failure_probability": u(0.0, 0.05, 3),
                                     "failure_s": round(acts["play"]["duration_s"] + 10.0, 1)}
        acts["dance"]["variation"] = {"rate_spread": u(0.0, 0.15)}
    return tomli_w.dumps(raw)
