"""Many runs of the protocol over seeds and policies, summarised as Table 3 with CIs."""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from typing import Any

from maggie_hw.decision.schedule import PHASES
from maggie_hw.loop.environment import Environment
from maggie_hw.loop.experiment import PolicyFactory, RunResult, run_protocol
from maggie_hw.loop.stats import mean_ci95
from maggie_hw.scenario.model import Scenario

Progress = Callable[[str, int], None]
EnvFactory = Callable[[Scenario], Environment]


def run_many(scenario: Scenario, make_env: EnvFactory,
             policies: Sequence[str] | Mapping[str, str | PolicyFactory], seeds: Sequence[int],
             hours: dict[str, float] | None = None, progress: Progress | None = None,
             prior: Scenario | None = None) -> dict[str, list[RunResult]]:
    """Every policy on the same seeds, each run in a fresh ``make_env(scenario)``;
    ``policies`` names the paper's, or maps report names to factories;
    ``progress(policy, seed)`` after each run."""
    named = policies if isinstance(policies, Mapping) else {p: p for p in policies}
    out: dict[str, list[RunResult]] = {}
    for name, policy in named.items():
        runs = out[name] = []
        for seed in seeds:
            runs.append(run_protocol(scenario, policy, seed, make_env(scenario), hours=hours, prior=prior))
            if progress is not None:
                progress(name, seed)
    return out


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
