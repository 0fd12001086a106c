"""Many runs of the protocol summarised as Table 3: per phase, means with 95 % CIs."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

from maggie_hw.decision.schedule import PHASES
from maggie_hw.loop.experiment import RunResult
from maggie_hw.loop.stats import mean_ci95
from maggie_hw.scenario.model import Scenario

NAN = float("nan")


def summarise(runs: Sequence[RunResult]) -> dict[str, dict[str, Any]]:
    """Per phase: mean over runs, with 95 % CI half-widths for Wb and secure time."""
    phases: dict[str, dict[str, Any]] = {}
    for phase in PHASES:
        metrics = [r.phases[phase] for r in runs]
        # a phase without a decision has no figures: time spent waiting for the boards
        # before the first skill is no result of the policy's
        decided = [m for m in metrics if m.decisions]
        wb, wb_ci = mean_ci95([m.wellbeing_mean for m in decided]) if decided else (NAN, NAN)
        sec, sec_ci = mean_ci95([m.secure_fraction for m in decided]) if decided else (NAN, NAN)
        phases[phase] = {
            "wellbeing_mean": wb, "wellbeing_ci95": _clean(wb_ci),
            "secure_fraction": sec, "secure_fraction_ci95": _clean(sec_ci),
            "depletions": sum(m.depletions for m in metrics) / len(metrics),
            "decisions": sum(m.decisions for m in metrics) / len(metrics),
            "hours": sum(m.duration_s for m in metrics) / len(metrics) / 3600.0,
        }
    return phases


def _clean(x: float) -> float | None:
    return None if math.isnan(x) else x


def report(scenario: Scenario, results: dict[str, list[RunResult]]) -> dict[str, Any]:
    """The JSON shape of ``maggie simulate --json``."""
    seeds = len(next(iter(results.values())))
    return {"scenario": scenario.name, "seeds": seeds,
            "results": [{"policy": p, "phases": summarise(runs)} for p, runs in results.items()]}
