"""Figures from a decision log (matplotlib): the paper's Fig 4/5, wellbeing and drives.

The Q-values are rebuilt from the updates the log's rows carry (every update's new value),
so the figures need nothing but the log and the scenario.
"""

from __future__ import annotations

from collections.abc import Callable
from functools import partial
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from maggie_hw.decision.layout import ActionLayout  # noqa: E402
from maggie_hw.decision.qtables import ObjectQTables  # noqa: E402
from maggie_hw.scenario.model import Scenario  # noqa: E402
from maggie_hw.service.decision_log import DecisionLog  # noqa: E402


def tables_from_log(log: DecisionLog, scenario: Scenario) -> ObjectQTables:
    tables = ObjectQTables(ActionLayout(scenario), scenario.personality.initial_q)
    for row in log.rows():
        if row["update_index"] is None:
            continue
        spec = scenario.actions[scenario.action_index(row["action"])]
        obj = scenario.objects[spec.obj]
        tables.tables[spec.obj][scenario.inner_states.index(row["q_inner"]),
                                obj.states.index(row["q_state"]), spec.local] = row["q_after"]
    return tables


def plot_qvalues(tables: ObjectQTables, scenario: Scenario, inner: str, path: Path) -> Path:
    return _save(qvalue_figure(tables, scenario, inner), path)


def qvalue_figure(tables: ObjectQTables, scenario: Scenario, inner: str) -> Any:
    """One panel per object state: the Q-value of each feasible action (Fig 4/5), every panel
    on the same scale so that bars compare across panels."""
    layout = tables.layout
    panels = [(oi, si) for oi, o in enumerate(scenario.objects) for si in range(len(o.states))
              if layout.local_feasible[oi][si]]
    cols = 3
    rows = (len(panels) + cols - 1) // cols
    fig, axes = plt.subplots(rows, cols, figsize=(4 * cols, 3 * rows), squeeze=False,
                             sharey=True)
    ii = scenario.inner_states.index(inner)
    for k, (ax, (oi, si)) in enumerate(zip(axes.flat, panels)):
        obj = scenario.objects[oi]
        acts = layout.local_feasible[oi][si]
        names = [scenario.actions[obj.actions[a]].name for a in acts]
        values = [tables.tables[oi][ii, si, a] for a in acts]
        ax.bar(names, values, color="tab:blue")
        ax.axhline(0, color="black", linewidth=0.6)
        ax.set_title(f"{obj.name}: {obj.states[si]}")
        ax.tick_params(axis="x", labelrotation=20)
        if k % cols == 0:
            ax.set_ylabel("Q-value")
    for ax in list(axes.flat)[len(panels):]:
        ax.axis("off")
    fig.suptitle(f"Q-values when {inner} is the dominant motivation (one scale for every panel)")
    return fig


def _save(fig: Any, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


GAP_S = 1.0         # robot time between two steps that is no step: paused or e-stopped


def _series(rows: list[dict[str, Any]], before: Callable[[dict[str, Any]], float],
            after: Callable[[dict[str, Any]], float]) -> tuple[np.ndarray, np.ndarray]:
    """Each step from its start to its end; a gap between steps breaks the line (NaN)."""
    t: list[float] = []
    v: list[float] = []
    end = None
    for row in rows:
        if end is not None and row["time_s"] > end + GAP_S:
            t.append(end)
            v.append(float("nan"))
        t += [row["time_s"], row["time_s"] + row["duration_s"]]
        v += [before(row), after(row)]
        end = row["time_s"] + row["duration_s"]
    return np.array(t) / 60.0, np.array(v, dtype=float)


def _mark_events(ax: Any, rows: list[dict[str, Any]]) -> None:
    """Shade the time no skill ran (paused, e-stopped), mark e-stops and the switch to exploit."""
    end = None
    shaded = estopped = switched = False
    for row in rows:
        if end is not None and row["time_s"] > end + GAP_S:
            ax.axvspan(end / 60.0, row["time_s"] / 60.0, color="gray", alpha=0.2,
                       label=None if shaded else "no skill running (paused or e-stopped)")
            shaded = True
        if row["status"] == "canceled" and "e-stop" in row["reason"]:
            ax.axvline((row["time_s"] + row["duration_s"]) / 60.0, color="tab:red", linewidth=0.8,
                       label=None if estopped else "e-stop")
            estopped = True
        if row["phase"] == "exploit" and not switched:
            ax.axvline(row["time_s"] / 60.0, color="black", linestyle="--", label="exploit starts")
            switched = True
        end = row["time_s"] + row["duration_s"]


def _timeline(fig: Any, ax: Any, ylabel: str, title: str) -> Any:
    ax.set_xlabel("robot time (min)")
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0)   # beside, not over
    return fig


def plot_wellbeing(log: DecisionLog, scenario: Scenario, path: Path) -> Path:
    return _save(wellbeing_figure(list(log.rows()), scenario, log.policy), path)


def wellbeing_figure(rows: list[dict[str, Any]], scenario: Scenario, policy: str) -> Any:
    t, wb = _series(rows, lambda r: r["wellbeing"], lambda r: r["wellbeing_after"])
    fig, ax = plt.subplots(figsize=(11, 3.5))
    ax.axhspan(scenario.secure, scenario.wellbeing_ideal, color="tab:green", alpha=0.15,
               label=f"secure area (Wb ≥ {scenario.secure:g})")
    ax.plot(t, wb, color="tab:blue", linewidth=0.9, label="wellbeing")
    _mark_events(ax, rows)
    return _timeline(fig, ax, "Wb", f"Wellbeing over robot time ({scenario.name}, "
                                    f"{policy or 'policy unrecorded'})")


def plot_drives(log: DecisionLog, scenario: Scenario, path: Path) -> Path:
    return _save(drives_figure(list(log.rows()), scenario), path)


def drives_figure(rows: list[dict[str, Any]], scenario: Scenario) -> Any:
    fig, ax = plt.subplots(figsize=(11, 3.5))
    for d in scenario.drives:
        t, v = _series(rows, partial(_drive, "drives", d.name), partial(_drive, "drives_after", d.name))
        ax.plot(t, v, linewidth=0.9, label=d.name)
    ax.axhline(scenario.activation, color="gray", linestyle=":", label="activation level")
    _mark_events(ax, rows)
    return _timeline(fig, ax, "drive", f"Drives over robot time ({scenario.name})")


def _drive(column: str, name: str, row: dict[str, Any]) -> float:
    return float(row[column][name])


def plot_all(log: DecisionLog, scenario: Scenario, out_dir: Path) -> list[Path]:
    out_dir.mkdir(parents=True, exist_ok=True)
    tables = tables_from_log(log, scenario)
    paths = [plot_qvalues(tables, scenario, inner, out_dir / f"qvalues_{inner}.png")
             for inner in scenario.motivations]
    paths.append(plot_wellbeing(log, scenario, out_dir / "wellbeing.png"))
    paths.append(plot_drives(log, scenario, out_dir / "drives.png"))
    return paths
