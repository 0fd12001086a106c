"""Figures from a decision log (matplotlib): the paper's Fig 4/5, wellbeing and drives.

The Q-values are rebuilt from the updates the log's rows carry (every update's new value),
so the figures need nothing but the log and the scenario.
"""

from __future__ import annotations

from pathlib import Path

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
    """One panel per object state: the Q-value of each feasible action (Fig 4/5)."""
    layout = tables.layout
    panels = [(oi, si) for oi, o in enumerate(scenario.objects) for si in range(len(o.states))
              if layout.local_feasible[oi][si]]
    cols = 3
    rows = (len(panels) + cols - 1) // cols
    fig, axes = plt.subplots(rows, cols, figsize=(4 * cols, 3 * rows), squeeze=False)
    ii = scenario.inner_states.index(inner)
    for ax, (oi, si) in zip(axes.flat, panels):
        obj = scenario.objects[oi]
        acts = layout.local_feasible[oi][si]
        names = [scenario.actions[obj.actions[a]].name for a in acts]
        values = [tables.tables[oi][ii, si, a] for a in acts]
        ax.bar(names, values, color="tab:blue")
        ax.axhline(0, color="black", linewidth=0.6)
        ax.set_title(f"{obj.name}: {obj.states[si]}")
        ax.tick_params(axis="x", labelrotation=20)
    for ax in list(axes.flat)[len(panels):]:
        ax.axis("off")
    fig.suptitle(f"Q-values when {inner} is the dominant motivation")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def _series(log: DecisionLog, key_before, key_after):
    t, v = [], []
    for row in log.rows():
        t += [row["time_s"], row["time_s"] + row["duration_s"]]
        v += [key_before(row), key_after(row)]
    return np.array(t) / 60.0, v


def _save_timeline(fig, ax, ylabel: str, legend: str, path: Path) -> Path:
    ax.set_xlabel("robot time (min)")
    ax.set_ylabel(ylabel)
    ax.legend(loc=legend)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def plot_wellbeing(log: DecisionLog, scenario: Scenario, path: Path) -> Path:
    t, wb = _series(log, lambda r: r["wellbeing"], lambda r: r["wellbeing_after"])
    fig, ax = plt.subplots(figsize=(10, 3.5))
    ax.axhspan(scenario.secure, scenario.wellbeing_ideal, color="tab:green", alpha=0.15,
               label=f"secure area (Wb ≥ {scenario.secure:g})")
    ax.plot(t, wb, color="tab:blue", linewidth=0.9, label="wellbeing")
    for row in log.rows():
        if row["phase"] == "exploit":
            ax.axvline(row["time_s"] / 60.0, color="gray", linestyle="--", label="exploit starts")
            break
    return _save_timeline(fig, ax, "Wb", "lower right", path)


def plot_drives(log: DecisionLog, scenario: Scenario, path: Path) -> Path:
    fig, ax = plt.subplots(figsize=(10, 3.5))
    for d in scenario.drives:
        t, v = _series(log, lambda r, n=d.name: r["drives"][n], lambda r, n=d.name: r["drives_after"][n])
        ax.plot(t, v, linewidth=0.9, label=d.name)
    ax.axhline(scenario.activation, color="gray", linestyle=":", label="activation level")
    return _save_timeline(fig, ax, "drive", "upper right", path)


def plot_all(log: DecisionLog, scenario: Scenario, out_dir: Path) -> list[Path]:
    out_dir.mkdir(parents=True, exist_ok=True)
    tables = tables_from_log(log, scenario)
    paths = [plot_qvalues(tables, scenario, inner, out_dir / f"qvalues_{inner}.png")
             for inner in scenario.motivations]
    paths.append(plot_wellbeing(log, scenario, out_dir / "wellbeing.png"))
    paths.append(plot_drives(log, scenario, out_dir / "drives.png"))
    return paths
