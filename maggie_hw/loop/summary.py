"""Many runs of the protocol summarised as Table 3: per phase, means with 95 % CIs."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

from maggie_hw.decision.schedule import PHASES
from maggie_hw.loop.experiment import RunResult
from maggie_hw.loop.stats import fraction_interval, mean_ci95
from maggie_hw.scenario.model import Scenario

NAN = float("nan")


def summarise(runs: Sequence[RunResult]) -> dict[str, dict[str, Any]]:
    """Per phase: mean over runs, with the 95 % CI half-width of Wb (Student's t) and the 95 %
    interval of the secure fraction (a bootstrap over the runs: within 0..1)."""
    phases: dict[str, dict[str, Any]] = {}
    for phase in PHASES:
        metrics = [r.phases[phase] for r in runs]
        # a phase without a decision has no figures: time spent waiting for the boards
        # before the first skill is no result of the policy's
        decided = [m for m in metrics if m.decisions]
        wb, wb_ci = mean_ci95([m.wellbeing_mean for m in decided]) if decided else (NAN, NAN)
        fractions = [m.secure_fraction for m in decided]
        sec = sum(fractions) / len(fractions) if decided else NAN
        interval = fraction_interval(fractions)
        phases[phase] = {
            "wellbeing_mean": wb, "wellbeing_ci95": _clean(wb_ci),
            "secure_fraction": sec, "secure_fraction_interval": None if interval is None else list(interval),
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
