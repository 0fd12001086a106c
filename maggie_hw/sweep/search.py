"""A search over the spec's ranges for the personality that keeps the robot best: an Optuna study.

Each trial is one point of the ranges, scored by the spec's metric (by default the exploit
phase's secure fraction) averaged over the tuning seeds, every scenario and every policy.
The study lives in its own storage (SQLite), so a search stopped at any moment resumes: a
trial that was running when it stopped is marked failed and proposed again, and its runs,
kept in the results table, are not redone. The best point is then judged on held-out seeds
against the scenarios as written, so that what is reported is not what the search tuned on.
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from maggie_hw.errors import ConfigError, MaggieError
from maggie_hw.sweep.backends import Backend
from maggie_hw.sweep.execute import OnDone, execute, metric_of
from maggie_hw.sweep.spec import Range, RunTask, SweepSpec
from maggie_hw.sweep.table import ResultsTable

OnTrial = Callable[[int, dict[str, Any], float, float], None]   # number, params, value, best value
MAX_FAILED_IN_A_ROW = 20


@dataclass
class SearchResult:
    trials: int                        # complete trials in the study
    best_params: dict[str, Any]        # dotted key -> value
    best_value: float                  # on the tuning seeds
    default_holdout: list[float]       # the metric on the held-out seeds: the scenarios as written
    best_holdout: list[float]          # ... and with the best point


def spec_digest(spec: SweepSpec) -> str:
    """What a study's trials are comparable under: change any of it and it is another study."""
    assert spec.search is not None
    s = spec.search
    inputs = {"worlds": [(w.name, hashlib.sha256(w.text.encode()).hexdigest()) for w in spec.worlds],
              "prior": None if spec.prior is None else hashlib.sha256(spec.prior.text.encode()).hexdigest(),
              "policies": spec.policies, "seeds": spec.seeds, "hours": spec.hours, "metric": s.metric,
              "ranges": {k: vars(r) for k, r in s.ranges.items()}}
    return hashlib.sha256(json.dumps(inputs, sort_keys=True, default=list).encode()).hexdigest()[:16]


def _suggest(trial: Any, key: str, r: Range) -> Any:
    if r.choices:
        return trial.suggest_categorical(key, list(r.choices))
    if r.integer:
        return trial.suggest_int(key, int(r.low), int(r.high), log=r.log)
    return trial.suggest_float(key, r.low, r.high, log=r.log)


def open_study(spec: SweepSpec, storage: Path) -> Any:
    try:
        import optuna
    except ImportError:
        raise ConfigError("a [search] needs Optuna, an optional extra: pip install 'maggie-hw[search]'") \
            from None
    assert spec.search is not None
    optuna.logging.set_verbosity(logging.WARNING)
    try:
        study = optuna.create_study(
            study_name=spec.name, storage=f"sqlite:///{storage}",
            direction="maximize" if spec.search.direction == "maximize" else "minimize",
            load_if_exists=True, sampler=optuna.samplers.TPESampler(seed=spec.search.sampler_seed))
    except Exception as exc:                 # sqlalchemy's and optuna's own: a storage we cannot use
        raise ConfigError(f"{storage}: cannot use this as the study's storage: {exc}") from None
    digest = spec_digest(spec)
    made_for = study.user_attrs.get("spec_digest")
    if made_for is None:
        study.set_user_attr("spec_digest", digest)
    elif made_for != digest:
        raise ConfigError(f"{storage}: study {spec.name!r} was made for other scenarios, seeds, "
                          "ranges or metric: give the spec another name, or another --storage")
    if study.direction.name.lower() != spec.search.direction:
        raise ConfigError(f"{storage}: study {spec.name!r} was made to {study.direction.name.lower()}")
    return study


def resume_stale(study: Any) -> int:
    """Trials left running by a search that was stopped: failed, and their points proposed again."""
    from optuna.trial import TrialState

    stale = study.get_trials(deepcopy=False, states=(TrialState.RUNNING,))
    for t in stale:
        study.tell(t.number, state=TrialState.FAIL)
        study.enqueue_trial(t.params, skip_if_exists=False)
    return len(stale)


def complete_trials(study: Any) -> int:
    from optuna.trial import TrialState

    return len(study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,)))


def run_search(spec: SweepSpec, table: ResultsTable, backend: Backend, storage: Path,
               on_done: OnDone | None = None, on_trial: OnTrial | None = None) -> SearchResult:
    """Trials until the study holds ``trials`` complete ones, then the held-out comparison."""
    from optuna.trial import TrialState

    search = spec.search
    assert search is not None
    study = open_study(spec, storage)
    resume_stale(study)
    failed = 0
    while complete_trials(study) < search.trials:
        trial = study.ask()
        params = {k: _suggest(trial, k, r) for k, r in search.ranges.items()}
        try:
            tasks = spec.tasks(tuple(params[k] for k in spec.keys))
        except MaggieError:                  # a point the scenario refuses (keys checked together)
            study.tell(trial, state=TrialState.FAIL)
            failed += 1
            if failed >= MAX_FAILED_IN_A_ROW:
                raise
            continue
        failed = 0
        execute(tasks, table, backend, on_done)
        values = metric_of(table, tasks, search.metric)
        value = sum(values) / len(values)
        # what Optuna's own tools (optuna-dashboard) then show beside the value: each seed's
        trial.set_user_attr("values", values)
        trial.set_user_attr("run_ids", [t.run_id for t in tasks])
        study.tell(trial, value)
        if on_trial is not None:
            on_trial(trial.number, params, value, study.best_value)
    best = study.best_trial
    best_values = tuple(best.params[k] for k in spec.keys)
    default = spec.tasks((), search.holdout_seeds)
    tuned = spec.tasks(best_values, search.holdout_seeds)
    execute(default + tuned, table, backend, on_done)
    result = SearchResult(complete_trials(study), {k: best.params[k] for k in spec.keys}, best.value,
                          metric_of(table, default, search.metric), metric_of(table, tuned, search.metric))
    study.set_user_attr("held_out", held_out_record(result, search.holdout_seeds, best.number,
                                                    default, tuned))
    return result


def held_out_record(result: SearchResult, seeds: Sequence[int], trial: int,
                    default: Sequence[RunTask], tuned: Sequence[RunTask]) -> dict[str, Any]:
    """The held-out comparison as the study keeps it (JSON): what ``maggie sweep`` prints."""
    from maggie_hw.loop.stats import mean_ci95

    def side(values: Sequence[float], tasks: Sequence[RunTask]) -> dict[str, Any]:
        mean, ci = mean_ci95(list(values))
        return {"values": list(values), "run_ids": [t.run_id for t in tasks], "mean": mean,
                "ci95": ci if math.isfinite(ci) else None}

    return {"seeds": list(seeds), "best_trial": trial, "best_params": result.best_params,
            "default": side(result.default_holdout, default), "tuned": side(result.best_holdout, tuned)}


def search_runs(spec: SweepSpec, complete: int = 0) -> int:
    """How many runs the rest of a search takes, ``complete`` trials being done, for its
    progress bar (a run found in the table does not count when it is skipped)."""
    assert spec.search is not None
    per_point = len(spec.worlds) * len(spec.policies)
    trials = max(spec.search.trials - complete, 0)
    return per_point * (trials * len(spec.seeds) + 2 * len(spec.search.holdout_seeds))
