"""Figures from a decision log (matplotlib): the paper's Fig 4/5, wellbeing and drives.

The Q-values are rebuilt from the updates the log's rows carry (every update's new value),
and — for a log in a maggied state directory — from the tables loaded into the service
(``console load``, ``initial_tables``: the journal's load lines and the files they keep), each
applied at the update it was loaded at and marked on the timelines.
"""

from __future__ import annotations

import contextlib
import json
from collections.abc import Callable, Sequence
from functools import partial
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from maggie_hw.decision.layout import ActionLayout  # noqa: E402
from maggie_hw.decision.qtables import ObjectQTables, load_tables  # noqa: E402
from maggie_hw.errors import StateFileError  # noqa: E402
from maggie_hw.scenario.model import Scenario  # noqa: E402
from maggie_hw.service.decision_log import DecisionLog  # noqa: E402


def loads_beside(log_path: Path) -> list[dict[str, Any]]:
    """The loads of the journal beside a decision log (none when there is no journal)."""
    journal = log_path.parent / "journal.jsonl"
    out = []
    try:
        lines = journal.read_bytes().split(b"\n")[1:]
    except OSError:
        return []
    for raw in lines:
        with contextlib.suppress(ValueError, UnicodeDecodeError, IndexError):   # a torn tail
            entry = json.loads(raw.decode().split(" ", 1)[1])
            if isinstance(entry, dict) and entry.get("kind") == "load":
                out.append(entry)
    return out


def tables_from_log(log: DecisionLog, scenario: Scenario,
                    loads: list[dict[str, Any]] | None = None) -> ObjectQTables:
    """The tables after every update of the log, and every load (``loads_beside``) at its
    update: what the service held."""
    tables = ObjectQTables(ActionLayout(scenario), scenario.personality.initial_q)
    pending = sorted(loads or [], key=lambda e: e["at"])

    def load_until(index: float) -> None:
        while pending and pending[0]["at"] <= index:
            entry = pending.pop(0)
            with contextlib.suppress(StateFileError):     # a plan (model-based): no tables
                load_tables(tables, log.path.parent / entry["file"], numbers_may_differ=True)

    for row in log.rows():
        if row["update_index"] is None:
            continue
        load_until(row["update_index"])
        spec = scenario.actions[scenario.action_index(row["action"])]
        obj = scenario.objects[spec.obj]
        tables.tables[spec.obj][scenario.inner_states.index(row["q_inner"]),
                                obj.states.index(row["q_state"]), spec.local] = row["q_after"]
    load_until(float("inf"))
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


GAP_S = 1.0         # robot time between two steps that may be no step: paused or e-stopped ...
LAG_TIMES = 10.0    # ... when longer than this many times the usual gap (the stack's own lag)
ENOUGH_GAPS = 10    # gaps needed to tell the usual one


def gap_threshold(rows: list[dict[str, Any]]) -> float:
    """How long a time between two steps is a hold (paused, e-stopped, waiting) rather than
    the stack's own lag: on a time-scaled robot a millisecond of wall time between two skills
    is a robot-second at scale 1000, and such gaps come after every skill."""
    gaps = [max(b["time_s"] - (a["time_s"] + a["duration_s"]), 0.0) for a, b in zip(rows, rows[1:])]
    if len(gaps) < ENOUGH_GAPS:                 # too few to tell what is usual
        return GAP_S
    return max(GAP_S, LAG_TIMES * float(np.median(gaps)))


def _series(rows: list[dict[str, Any]], before: Callable[[dict[str, Any]], float],
            after: Callable[[dict[str, Any]], float]) -> tuple[np.ndarray, np.ndarray]:
    """Each step from its start to its end; a gap between steps breaks the line (NaN)."""
    t: list[float] = []
    v: list[float] = []
    end = None
    gap = gap_threshold(rows)
    for row in rows:
        if end is not None and row["time_s"] > end + gap:
            t.append(end)
            v.append(float("nan"))
        t += [row["time_s"], row["time_s"] + row["duration_s"]]
        v += [before(row), after(row)]
        end = row["time_s"] + row["duration_s"]
    return np.array(t) / 60.0, np.array(v, dtype=float)


def _mark_events(ax: Any, rows: list[dict[str, Any]], loads: Sequence[float] = ()) -> None:
    """Shade the time no skill ran (paused, e-stopped), mark e-stops, tables loaded (at the
    robot times ``loads``) and the switch to exploit."""
    end = None
    shaded = estopped = switched = False
    gap = gap_threshold(rows)
    for k, t in enumerate(loads):
        ax.axvline(t / 60.0, color="tab:purple", linestyle="-.", linewidth=0.9,
                   label=None if k else "tables loaded")
    for row in rows:
        if end is not None and row["time_s"] > end + gap:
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


def plot_wellbeing(log: DecisionLog, scenario: Scenario, path: Path, loads: Sequence[float] = ()) -> Path:
    return _save(wellbeing_figure(list(log.rows()), scenario, log.policy, loads), path)


def wellbeing_figure(rows: list[dict[str, Any]], scenario: Scenario, policy: str,
                     loads: Sequence[float] = ()) -> Any:
    t, wb = _series(rows, lambda r: r["wellbeing"], lambda r: r["wellbeing_after"])
    fig, ax = plt.subplots(figsize=(11, 3.5))
    ax.axhspan(scenario.secure, scenario.wellbeing_ideal, color="tab:green", alpha=0.15,
               label=f"secure area (Wb ≥ {scenario.secure:g})")
    ax.plot(t, wb, color="tab:blue", linewidth=0.9, label="wellbeing")
    _mark_events(ax, rows, loads)
    return _timeline(fig, ax, "Wb", f"Wellbeing over robot time ({scenario.name}, "
                                    f"{policy or 'policy unrecorded'})")


def plot_drives(log: DecisionLog, scenario: Scenario, path: Path, loads: Sequence[float] = ()) -> Path:
    return _save(drives_figure(list(log.rows()), scenario, loads), path)


def drives_figure(rows: list[dict[str, Any]], scenario: Scenario, loads: Sequence[float] = ()) -> Any:
    fig, ax = plt.subplots(figsize=(11, 3.5))
    for d in scenario.drives:
        t, v = _series(rows, partial(_drive, "drives", d.name), partial(_drive, "drives_after", d.name))
        ax.plot(t, v, linewidth=0.9, label=d.name)
    ax.axhline(scenario.activation, color="gray", linestyle=":", label="activation level")
    _mark_events(ax, rows, loads)
    return _timeline(fig, ax, "drive", f"Drives over robot time ({scenario.name})")


def _drive(column: str, name: str, row: dict[str, Any]) -> float:
    return float(row[column][name])


def plot_all(log: DecisionLog, scenario: Scenario, out_dir: Path) -> list[Path]:
    out_dir.mkdir(parents=True, exist_ok=True)
    loads = loads_beside(log.path)
    tables = tables_from_log(log, scenario, loads)
    paths = [plot_qvalues(tables, scenario, inner, out_dir / f"qvalues_{inner}.png")
             for inner in scenario.motivations]
    at = [float(e.get("robot_s", 0.0)) for e in loads]
    paths.append(plot_wellbeing(log, scenario, out_dir / "wellbeing.png", at))
    paths.append(plot_drives(log, scenario, out_dir / "drives.png", at))
    return paths
