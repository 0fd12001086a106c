"""Run a sweep's tasks through a backend into its results table, skipping what is done.

A run already in the table (same inputs, hence same identity) is not run again: this is what
makes a killed sweep resume where it stopped, a grid that grows reuse the points it had, and a
search that proposes a point twice pay for it once.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

from maggie_hw.sweep.backends import Backend, Outcome
from maggie_hw.sweep.spec import RunTask, SweepSpec
from maggie_hw.sweep.table import ResultsTable

OnDone = Callable[[RunTask, Outcome], None]


def pending(tasks: Sequence[RunTask], table: ResultsTable) -> list[RunTask]:
    """The tasks not in the table yet, each once (two grid points can be one run)."""
    seen = set(table.done)
    out = []
    for t in tasks:
        if t.run_id not in seen:
            seen.add(t.run_id)
            out.append(t)
    return out


def execute(tasks: Sequence[RunTask], table: ResultsTable, backend: Backend,
            on_done: OnDone | None = None) -> None:
    """Run what of ``tasks`` is not done, writing each run to ``table`` as it finishes."""
    for task, outcome in backend.map_unordered(pending(tasks, table)):
        table.append(head(task), task.values, outcome)
        if on_done is not None:
            on_done(task, outcome)


def head(task: RunTask) -> dict[str, Any]:
    """The cells that say which run a row is of."""
    return {"run_id": task.run_id, "scenario": task.world.name,
            "prior": None if task.prior is None else task.prior.name, "policy": task.policy,
            "seed": task.seed}


def run_grid(spec: SweepSpec, table: ResultsTable, backend: Backend,
             on_done: OnDone | None = None) -> list[RunTask]:
    """Every run of the spec's grid; returns the grid's tasks (done before or now)."""
    tasks = spec.tasks()
    execute(tasks, table, backend, on_done)
    return tasks


def metric_of(table: ResultsTable, tasks: Sequence[RunTask], metric: str) -> list[float]:
    """``phase.figure`` of each task's run, from the table."""
    phase, _, figure = metric.partition(".")
    return [float(table.done[t.run_id][phase][figure]) for t in tasks]
