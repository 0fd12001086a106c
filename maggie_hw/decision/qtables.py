"""Q-tables: one per object for Object Q-Learning, or one over the product state.

Object table i has shape (inner states, states of object i, actions of object i); the
flat table has shape (inner states, joint external states, all actions). Entries for
infeasible actions keep their initial value and are never read by a max or a selection.

Saved as ``.npz`` without pickle: the arrays plus a JSON header holding a format version,
the table kind, the scenario's name and digest and the update count. Loading refuses a
file written for another scenario or kind, naming the file and what differs.
"""

from __future__ import annotations

import io
import json
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from maggie_hw.decision.layout import ActionLayout
from maggie_hw.errors import ConfigError, StateFileError
from maggie_hw.storage import atomic_write_bytes

FORMAT_VERSION = 1
MAX_TABLE_ENTRIES = 50_000_000      # 400 MB of float64


class ObjectQTables:
    """The per-object tables of Object Q-Learning."""

    kind = "object"

    def __init__(self, layout: ActionLayout, initial_q: float) -> None:
        self.layout = layout
        self.tables = [np.full((layout.n_inner, ns, max(na, 1)), initial_q, dtype=np.float64)
                       for ns, na in zip(layout.n_states, layout.n_local)]

    def arrays(self) -> dict[str, np.ndarray]:
        return {f"q_{o.name}": t for o, t in zip(self.layout.scenario.objects, self.tables)}

    def set_arrays(self, arrays: dict[str, np.ndarray]) -> None:
        for i, o in enumerate(self.layout.scenario.objects):
            self.tables[i][...] = arrays[f"q_{o.name}"]

    def fill(self, q: float) -> None:
        """Every entry back to ``q`` (the initial tables)."""
        for t in self.tables:
            t.fill(q)

    def best(self, obj: int, inner: int, state: int) -> float:
        """max_a Q_obj(inner, state, a) over the feasible actions; 0 with none (DESIGN §2)."""
        feasible = self.layout.local_feasible[obj][state]
        if not feasible:
            return 0.0
        row = self.tables[obj][inner, state]
        return max(row[a] for a in feasible)

    def value(self, action: int, inner: int, states: tuple[int, ...]) -> float:
        obj = self.layout.action_obj[action]
        return float(self.tables[obj][inner, states[obj], self.layout.action_local[action]])


class FlatQTable:
    """Plain Q-learning over the full product state (a baseline)."""

    kind = "flat"

    def __init__(self, layout: ActionLayout, initial_q: float) -> None:
        self.layout = layout
        entries = layout.n_inner * layout.n_joint * layout.n_actions
        if entries > MAX_TABLE_ENTRIES:
            raise ConfigError(f"flat Q-learning needs a table of {entries:.3g} entries "
                              f"({entries * 8 / 1e9:.3g} GB) for this scenario's {layout.n_joint:.3g} "
                              "joint object states: too large (oql and model-based learn per object)")
        self.table = np.full((layout.n_inner, layout.n_joint, layout.n_actions), initial_q)

    def arrays(self) -> dict[str, np.ndarray]:
        return {"q_flat": self.table}

    def set_arrays(self, arrays: dict[str, np.ndarray]) -> None:
        self.table[...] = arrays["q_flat"]

    def fill(self, q: float) -> None:
        self.table.fill(q)

    def best(self, inner: int, states: tuple[int, ...]) -> float:
        feasible = self.layout.feasible(states)
        if not feasible:
            return 0.0
        row = self.table[inner, self.layout.joint_index(states)]
        return max(row[a] for a in feasible)

    def value(self, action: int, inner: int, states: tuple[int, ...]) -> float:
        return float(self.table[inner, self.layout.joint_index(states), action])


QTables = ObjectQTables | FlatQTable


def save_tables(tables: QTables, path: str | Path, extra: dict[str, Any] | None = None) -> None:
    """Write ``tables`` atomically (temp file, fsync, rename, fsync of the directory)."""
    scenario = tables.layout.scenario
    header = {"format": "maggie-hw-qtables", "version": FORMAT_VERSION, "kind": tables.kind,
              "scenario": scenario.name, "scenario_digest": scenario.digest, **(extra or {})}
    buf = io.BytesIO()
    arrays = {"header": np.frombuffer(json.dumps(header).encode(), dtype=np.uint8), **tables.arrays()}
    np.savez(buf, allow_pickle=False, **arrays)
    atomic_write_bytes(Path(path), buf.getvalue())


def load_tables(tables: QTables, path: str | Path) -> dict[str, Any]:
    """Fill ``tables`` from ``path``; returns the header. Raises StateFileError on any mismatch."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {k: data[k] for k in data.files}
    except FileNotFoundError:
        raise StateFileError(f"{path}: no such Q-table file") from None
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as exc:
        raise StateFileError(f"{path}: not a readable Q-table file ({exc})") from None
    try:
        header = json.loads(arrays.pop("header").tobytes().decode())
    except (KeyError, ValueError, UnicodeDecodeError):
        raise StateFileError(f"{path}: no valid header; not a maggie-hw Q-table file") from None
    if header.get("format") != "maggie-hw-qtables":
        raise StateFileError(f"{path}: not a maggie-hw Q-table file")
    if header.get("version") != FORMAT_VERSION:
        raise StateFileError(f"{path}: format version {header.get('version')!r}, "
                             f"this software reads version {FORMAT_VERSION}")
    if header.get("kind") != tables.kind:
        raise StateFileError(f"{path}: holds {header.get('kind')!r} tables, expected {tables.kind!r}")
    scenario = tables.layout.scenario
    if header.get("scenario_digest") != scenario.digest:
        raise StateFileError(f"{path}: written for scenario {header.get('scenario')!r} "
                             f"(digest {str(header.get('scenario_digest'))[:12]}), not for "
                             f"{scenario.name!r} (digest {scenario.digest[:12]})")
    expected = tables.arrays()
    if set(arrays) != set(expected):
        raise StateFileError(f"{path}: tables {sorted(arrays)} do not match {sorted(expected)}")
    for k, a in arrays.items():
        if a.shape != expected[k].shape or not np.all(np.isfinite(a)):
            raise StateFileError(f"{path}: table {k} has shape {a.shape} or non-finite values; "
                                 f"expected shape {expected[k].shape}")
    tables.set_arrays(arrays)
    return header
