"""Figures from a decision log (matplotlib): the paper's Fig 4/5, wellbeing and drives.

The Q-values are rebuilt from the updates the log's rows carry (every update's new value),
and — for the logs of a maggied state directory — from the tables loaded into the service
(``console load``, ``initial_tables``: the journal's load lines and the files they keep), each
applied at the update it was loaded at and marked on the timelines; where the first updates
were rotated away, from the snapshot on.
"""

from __future__ import annotations

import contextlib
import logging
from collections.abc import Callable, Iterable, Sequence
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
from maggie_hw.service.readers.log_set import LogSet  # noqa: E402
from maggie_hw.service.state.layout import SNAPSHOT  # noqa: E402

logger = logging.getLogger(__name__)


def tables_from_log(rows: Iterable[dict[str, Any]], scenario: Scenario,
                    loads: Sequence[dict[str, Any]] = (), tables_dir: Path | None = None,
                    since: tuple[ObjectQTables, int] | None = None) -> ObjectQTables:
    """The tables after every update of ``rows``, and every load (the journal's load lines,
    their files in ``tables_dir``) at its update: what the service held. ``since``: the tables
    it held at an update (its snapshot) — where the log's first updates were rotated away —
    from which the later rows and loads go on."""
    tables = ObjectQTables(ActionLayout(scenario), scenario.personality.initial_q)
    start = 0
    if since is not None:
        tables.set_arrays(since[0].arrays())
        start = since[1]
    pending = sorted((e for e in loads if e["at"] >= start), key=lambda e: e["at"])

    def load_until(index: float) -> None:
        while pending and pending[0]["at"] <= index:
            entry = pending.pop(0)
            if tables_dir is None:
                continue
            with contextlib.suppress(StateFileError):     # a plan (model-based): no tables
                load_tables(tables, tables_dir / entry["file"], numbers_may_differ=True)

    for row in rows:
        if row["update_index"] is None or row["update_index"] < start:
            continue
        load_until(row["update_index"])
        spec = scenario.actions[scenario.action_index(row["action"])]
        obj = scenario.objects[spec.obj]
        tables.tables[spec.obj][scenario.inner_states.index(row["q_inner"]),
                                obj.states.index(row["q_state"]), spec.local] = row["q_after"]
    load_until(float("inf"))
    return tables


def snapshot_tables(state_dir: Path | None, scenario: Scenario) -> tuple[ObjectQTables, int] | None:
    """The Q-tables a state directory's snapshot holds and the update they are at (None where
    there are none: no state directory, no snapshot, or a policy of another kind)."""
    if state_dir is None:
        return None
    tables = ObjectQTables(ActionLayout(scenario), scenario.personality.initial_q)
    try:
        header = load_tables(tables, state_dir / SNAPSHOT)
    except StateFileError:
        return None
    return tables, int(header.get("updates", 0))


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
# what a gap may be: the log says no step, not why (a machine that fell behind is one too)
GAP_LABEL = "no skill running (a pause, an e-stop, a hold, a restart or the machine behind)"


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


PHASE_LABELS = {"exploit": "exploit starts", "explore": "explore again"}
BY_OPERATOR = " (the operator's)"


def operator_switches(acts: Sequence[dict[str, Any]]) -> list[tuple[float, str]]:
    """(robot time, phase) of each switch of phase an operator made (the log's acts)."""
    return [(float(a["time_s"]), a["act"].split(" ", 1)[1]) for a in acts
            if str(a.get("act", "")).startswith("phase ") and a.get("time_s") is not None]


def _mark_events(ax: Any, rows: list[dict[str, Any]], loads: Sequence[float] = (),
                 switches: Sequence[tuple[float, str]] = ()) -> None:
    """Shade the time no skill ran (paused, e-stopped), mark e-stops, tables loaded (at the
    robot times ``loads``) and every switch of phase, either way: an operator's (``switches``,
    the log's acts: made between the step before and the step it shows in) or the service's
    own (exploit once the explore hours are done)."""
    end = None
    shaded = estopped = False
    switched: set[str] = set()                  # the kinds of switch marked so far (one legend each)
    phase = None
    start = -float("inf")                       # the previous row's start
    gap = gap_threshold(rows)
    for k, t in enumerate(loads):
        ax.axvline(t / 60.0, color="tab:purple", linestyle="-.", linewidth=0.9,
                   label=None if k else "tables loaded")
    for row in rows:
        if end is not None and row["time_s"] > end + gap:
            ax.axvspan(end / 60.0, row["time_s"] / 60.0, color="gray", alpha=0.2,
                       label=None if shaded else GAP_LABEL)
            shaded = True
        if row["status"] == "canceled" and "e-stop" in row["reason"]:
            ax.axvline((row["time_s"] + row["duration_s"]) / 60.0, color="tab:red", linewidth=0.8,
                       label=None if estopped else "e-stop")
            estopped = True
        if phase is not None and row["phase"] != phase:      # every switch, either way
            to = row["phase"]
            mine = any(p == to and start <= t <= row["time_s"] for t, p in switches)
            label = PHASE_LABELS.get(to, to) + (BY_OPERATOR if mine else "")
            ax.axvline(row["time_s"] / 60.0, color="black" if mine else "dimgray",
                       linestyle="--" if to == "exploit" else ":", gid=f"phase:{to}",
                       label=None if label in switched else label)
            switched.add(label)
        phase, start = row["phase"], row["time_s"]
        end = row["time_s"] + row["duration_s"]


def _timeline(fig: Any, ax: Any, ylabel: str, title: str) -> Any:
    ax.set_xlabel("robot time (min)")
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0)   # beside, not over
    return fig




def wellbeing_figure(rows: list[dict[str, Any]], scenario: Scenario, policy: str,
                     loads: Sequence[float] = (), switches: Sequence[tuple[float, str]] = ()) -> Any:
    t, wb = _series(rows, lambda r: r["wellbeing"], lambda r: r["wellbeing_after"])
    fig, ax = plt.subplots(figsize=(11, 3.5))
    ax.axhspan(scenario.secure, scenario.wellbeing_ideal, color="tab:green", alpha=0.15,
               label=f"secure area (Wb ≥ {scenario.secure:g})")
    ax.plot(t, wb, color="tab:blue", linewidth=0.9, label="wellbeing")
    _mark_events(ax, rows, loads, switches)
    return _timeline(fig, ax, "Wb", f"Wellbeing over robot time ({scenario.name}, "
                                    f"{policy or 'policy unrecorded'})")




def drives_figure(rows: list[dict[str, Any]], scenario: Scenario, loads: Sequence[float] = (),
                  switches: Sequence[tuple[float, str]] = ()) -> Any:
    fig, ax = plt.subplots(figsize=(11, 3.5))
    for d in scenario.drives:
        t, v = _series(rows, partial(_drive, "drives", d.name), partial(_drive, "drives_after", d.name))
        ax.plot(t, v, linewidth=0.9, label=d.name)
    ax.axhline(scenario.activation, color="gray", linestyle=":", label="activation level")
    _mark_events(ax, rows, loads, switches)
    return _timeline(fig, ax, "drive", f"Drives over robot time ({scenario.name})")


def _drive(column: str, name: str, row: dict[str, Any]) -> float:
    return float(row[column][name])


def plot_all(log: LogSet, scenario: Scenario, out_dir: Path) -> list[Path]:
    """Every figure of a set of logs. Where the set's first updates were rotated away, the
    Q-values go on from the state directory's snapshot (the tables the service held), or —
    with none — are those the log's own updates show, said on stderr."""
    out_dir.mkdir(parents=True, exist_ok=True)
    rows = list(log.rows())
    loads = [e for e in log.marks() if e.get("kind") == "load"]
    first = next((r["update_index"] for r in rows if r["update_index"] is not None), 0)
    since = snapshot_tables(log.state_dir, scenario) if first else None
    if first and since is None:
        logger.warning(f"the log's first update is {first} (the earlier ones are not in it): "
                       "the Q-values are those its own updates show")
    tables = tables_from_log(rows, scenario, loads, log.state_dir, since)
    paths = [plot_qvalues(tables, scenario, inner, out_dir / f"qvalues_{inner}.png")
             for inner in scenario.motivations]
    at = [float(e.get("robot_s", 0.0)) for e in loads]
    switches = operator_switches(log.acts())
    paths.append(_save(wellbeing_figure(rows, scenario, log.policy, at, switches), out_dir / "wellbeing.png"))
    paths.append(_save(drives_figure(rows, scenario, at, switches), out_dir / "drives.png"))
    return paths
