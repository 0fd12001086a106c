"""Q-tables: one per object for Object Q-Learning, or one over the product state.

Object table i has shape (inner states, states of object i, actions of object i); all of
them are views into one flat array, so that the values of many actions are gathered in
one indexing operation. The flat table is sparse: only the entries an update touched are
stored, per (inner state, joint external state) — the joint state of N objects has
exponentially many values, of which a robot visits a few thousand. Entries for infeasible
actions keep their initial value and are never read by a max or a selection.

Saved as ``.npz`` without pickle: the arrays plus a JSON header holding a format version,
the table kind, the scenario's name, its digest and the digest of its structure alone, and
the update count. Loading refuses a file written for another scenario or kind, naming the
file and what differs; tables trained in a world that differs only in its numbers may be
accepted as a starting point (``numbers_may_differ``).
"""

from __future__ import annotations

import hashlib
import io
import json
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from maggie_hw.decision.layout import ActionLayout
from maggie_hw.errors import ConfigError, StateFileError
from maggie_hw.scenario.model import Scenario, StateVector
from maggie_hw.scenario.structure import structure_digest
from maggie_hw.storage import atomic_write_bytes, read_bounded

FORMAT_VERSION = 1
MAX_TABLE_ENTRIES = 50_000_000      # 400 MB of float64


class ObjectQTables:
    """The per-object tables of Object Q-Learning."""

    kind = "object"

    def __init__(self, layout: ActionLayout, initial_q: float) -> None:
        self.layout = layout
        shapes = [(layout.n_inner, ns, max(na, 1)) for ns, na in zip(layout.n_states, layout.n_local)]
        sizes = [a * b * c for a, b, c in shapes]
        self.offsets = np.concatenate([[0], np.cumsum(sizes, dtype=np.int64)])[:-1]
        self.flat = np.full(int(sum(sizes)), initial_q, dtype=np.float64)
        self.tables = [self.flat[o:o + n].reshape(shape)
                       for o, n, shape in zip(self.offsets.tolist(), sizes, shapes)]
        self.version = 0            # bumped by every change not made through a policy's update

    def arrays(self) -> dict[str, np.ndarray]:
        return {f"q_{o.name}": t for o, t in zip(self.layout.scenario.objects, self.tables)}

    def set_arrays(self, arrays: dict[str, np.ndarray]) -> None:
        for i, o in enumerate(self.layout.scenario.objects):
            self.tables[i][...] = arrays[f"q_{o.name}"]
        self.version += 1

    def fill(self, q: float) -> None:
        """Every entry back to ``q`` (the initial tables)."""
        self.flat.fill(q)
        self.version += 1

    def changed(self) -> None:
        """Say that entries were written directly, so caches of maxima are rebuilt."""
        self.version += 1

    def best(self, obj: int, inner: int, state: int) -> float:
        """max_a Q_obj(inner, state, a) over the feasible actions; 0 with none (the README's
        model in brief)."""
        feasible = self.layout.local_feasible[obj][state]
        if not feasible:
            return 0.0
        row = self.tables[obj][inner, state]
        return max(row[a] for a in feasible)

    def value(self, action: int, inner: int, states: tuple[int, ...]) -> float:
        obj = self.layout.action_obj[action]
        return float(self.tables[obj][inner, states[obj], self.layout.action_local[action]])


class FlatQTable:
    """Plain Q-learning over the full product state (a baseline), stored sparsely: a row per
    (inner state, state vector) an update touched, holding only the touched actions; every
    other entry is the initial value."""

    kind = "flat"

    def __init__(self, layout: ActionLayout, initial_q: float) -> None:
        self.layout = layout
        self.initial_q = float(initial_q)
        self.rows: dict[tuple[int, StateVector], dict[int, float]] = {}
        self.entries = 0

    def row(self, inner: int, states: StateVector) -> dict[int, float] | None:
        return self.rows.get((inner, states))

    def get(self, inner: int, states: StateVector, action: int) -> float:
        row = self.rows.get((inner, states))
        return self.initial_q if row is None else row.get(action, self.initial_q)

    def set(self, inner: int, states: StateVector, action: int, value: float) -> None:
        row = self.rows.setdefault((inner, states), {})
        if action not in row:
            self.entries += 1
        row[action] = value

    def best(self, inner: int, states: StateVector) -> float:
        feasible = self.layout.feasible(states)
        if not feasible:
            return 0.0
        row = self.rows.get((inner, states))
        if row is None:
            return self.initial_q
        touched = [q for a, q in row.items() if self.layout.is_feasible(a, states)]
        untouched = len(feasible) > len(touched)
        return max(touched + [self.initial_q] * untouched)

    def value(self, action: int, inner: int, states: StateVector) -> float:
        return self.get(inner, states, action)

    def fill(self, q: float) -> None:
        """Every entry back to ``q`` (the initial tables)."""
        self.initial_q, self.rows, self.entries = float(q), {}, 0

    def memory_bytes(self) -> int:
        """About what the stored entries take: per touched entry its action and value, per
        row its key and its state vector (8 bytes per object)."""
        return self.entries * 16 + len(self.rows) * (8 * len(self.layout.n_states) + 64)

    def dense(self) -> np.ndarray:
        """The whole table (inner, joint state, action), for small scenarios and tests."""
        layout = self.layout
        entries = layout.n_inner * layout.n_joint * layout.n_actions
        if entries > MAX_TABLE_ENTRIES:
            raise ConfigError(f"the flat table of this scenario has {entries:.3g} entries: "
                              "too many to build whole")
        table = np.full((layout.n_inner, layout.n_joint, layout.n_actions), self.initial_q)
        for (inner, states), row in self.rows.items():
            for a, q in row.items():
                table[inner, layout.joint_index(states), a] = q
        return table

    def arrays(self) -> dict[str, np.ndarray]:
        """One line per touched entry: its state vector, inner state, action and value."""
        n = len(self.layout.n_states)
        states = np.zeros((self.entries, n), dtype=np.int32)
        inner = np.zeros(self.entries, dtype=np.int32)
        action = np.zeros(self.entries, dtype=np.int32)
        value = np.zeros(self.entries)
        k = 0
        for (i, s), row in self.rows.items():
            for a, q in row.items():
                states[k], inner[k], action[k], value[k] = s, i, a, q
                k += 1
        return {"flat_states": states, "flat_inner": inner, "flat_action": action, "flat_value": value}

    def set_arrays(self, arrays: dict[str, np.ndarray]) -> None:
        self.rows, self.entries = {}, 0
        for s, i, a, q in zip(arrays["flat_states"].tolist(), arrays["flat_inner"].tolist(),
                              arrays["flat_action"].tolist(), arrays["flat_value"].tolist()):
            self.set(i, tuple(s), a, q)

    def check_arrays(self, arrays: dict[str, np.ndarray]) -> str | None:
        """Why ``arrays`` cannot be this table's, or None."""
        n = len(arrays.get("flat_value", ()))
        shapes = {"flat_states": (n, len(self.layout.n_states)), "flat_inner": (n,),
                  "flat_action": (n,), "flat_value": (n,)}
        for k, shape in shapes.items():
            if k not in arrays or arrays[k].shape != shape:
                return f"table {k} missing or not of shape {shape}"
        if not np.all(np.isfinite(arrays["flat_value"])):
            return "non-finite values"
        if n and (arrays["flat_inner"].min() < 0 or arrays["flat_inner"].max() >= self.layout.n_inner
                  or arrays["flat_action"].min() < 0
                  or arrays["flat_action"].max() >= self.layout.n_actions
                  or (arrays["flat_states"] < 0).any()
                  or (arrays["flat_states"] >= np.array(self.layout.n_states)).any()):
            return "indices out of range"
        return None


QTables = ObjectQTables | FlatQTable


def file_header(scenario: Scenario, kind: str, extra: dict[str, Any] | None = None) -> dict[str, Any]:
    return {"format": "maggie-hw-qtables", "version": FORMAT_VERSION, "kind": kind,
            "scenario": scenario.name, "scenario_digest": scenario.digest,
            "structure_digest": structure_digest(scenario), **(extra or {})}


def write_tables_file(path: str | Path, header: dict[str, Any], arrays: dict[str, np.ndarray],
                      mode: int | None = None) -> None:
    """Write ``arrays`` and ``header`` atomically (temp file, fsync, rename, fsync of the
    directory), with ``mode`` (None: any new file's, 0666 less the umask)."""
    buf = io.BytesIO()
    np.savez(buf, allow_pickle=False, header=np.frombuffer(json.dumps(header).encode(), dtype=np.uint8),
             **arrays)
    atomic_write_bytes(Path(path), buf.getvalue(), mode=mode)


def arrays_digest(arrays: dict[str, np.ndarray], bound_to: str = "") -> str:
    """SHA-256 of ``arrays`` (each one's name, dtype, shape and bytes, by name) and of
    ``bound_to``: a snapshot carries the digest of its tables bound to the journal's, so
    another run's tables put under this run's header are found out."""
    h = hashlib.sha256(bound_to.encode())
    for name in sorted(arrays):
        a = np.ascontiguousarray(arrays[name])
        h.update(f"\0{name}\0{a.dtype.str}\0{a.shape}\0".encode())
        h.update(a.tobytes())
    return h.hexdigest()


MAX_TABLES_BYTES = 128 * 2**20      # a tables or plan file, on disk and unpacked
WHAT = "a maggie-hw tables file (an .npz written by maggie train or maggied)"
# what each kind of tables file holds, and which policies learn it, in a user's words
KIND_WORDS = {"object": "Q-tables of oql or no-collateral (one table per object)",
              "flat": "a flat Q-table of policy flat (one table over every state of the world)",
              "model-based": "a plan of model-based (no Q-tables)"}


def read_tables_file(path: str | Path, kind: str, scenario: Scenario, numbers_may_differ: bool = False,
                     data: bytes | None = None) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """(header, arrays) of a tables file of ``kind`` for ``scenario``; StateFileError on any
    mismatch. With ``numbers_may_differ`` a file written for a scenario of the same
    structure (objects, states, actions, wiring) and other numbers is accepted too.
    ``data``: the file's bytes, already read (the service checks and keeps exactly the bytes
    it read once); otherwise the file is read here, bounded (``storage.read_bounded``)."""
    path = Path(path)
    if data is None:
        data = read_bounded(path, MAX_TABLES_BYTES, WHAT)
    arrays = _npz_arrays(path, data)
    try:
        header = json.loads(arrays.pop("header").tobytes().decode())
    except (KeyError, ValueError, UnicodeDecodeError):
        raise StateFileError(f"{path}: no valid header; not a maggie-hw Q-table file") from None
    if not isinstance(header, dict) or header.get("format") != "maggie-hw-qtables":
        raise StateFileError(f"{path}: not a maggie-hw Q-table file")
    if header.get("version") != FORMAT_VERSION:
        raise StateFileError(f"{path}: format version {header.get('version')!r}, "
                             f"this software reads version {FORMAT_VERSION}")
    if header.get("kind") != kind:
        have = KIND_WORDS.get(str(header.get("kind")), f"tables of kind {header.get('kind')!r}")
        raise StateFileError(f"{path}: holds {have}; this needs {KIND_WORDS.get(kind, kind)}: "
                             "train (maggie train --policy) the policy that runs here")
    if header.get("scenario_digest") != scenario.digest:
        if not numbers_may_differ:
            raise StateFileError(f"{path}: written for scenario {header.get('scenario')!r} "
                                 f"(digest {str(header.get('scenario_digest'))[:12]}), not for "
                                 f"{scenario.name!r} (digest {scenario.digest[:12]})")
        if header.get("structure_digest") != structure_digest(scenario):
            raise StateFileError(f"{path}: written for scenario {header.get('scenario')!r}, whose "
                                 f"objects, states, actions or wiring are not those of {scenario.name!r}")
    return header, arrays


def _npz_arrays(path: Path, data: bytes) -> dict[str, np.ndarray]:
    """The arrays of an .npz held in ``data``: numeric arrays only (never pickled objects),
    their unpacked size bounded like the file's."""
    try:
        with zipfile.ZipFile(io.BytesIO(data)) as z:
            unpacked = sum(i.file_size for i in z.infolist())
    except (zipfile.BadZipFile, ValueError, EOFError) as exc:
        raise StateFileError(f"{path}: not a readable Q-table file ({exc}); expected {WHAT}") from None
    if unpacked > MAX_TABLES_BYTES:
        raise StateFileError(f"{path}: unpacks to {unpacked} bytes, more than {WHAT} may "
                             f"({MAX_TABLES_BYTES})")
    try:
        with np.load(io.BytesIO(data), allow_pickle=False) as npz:
            return {k: npz[k] for k in npz.files}
    except (ValueError, OSError, zipfile.BadZipFile, EOFError) as exc:
        why = "it holds pickled Python objects, which are never loaded" if "pickle" in str(exc) else str(exc)
        raise StateFileError(f"{path}: not a readable Q-table file ({why}); expected {WHAT}") from None


def save_tables(tables: QTables, path: str | Path, extra: dict[str, Any] | None = None,
                mode: int | None = None) -> None:
    """Write ``tables`` atomically (temp file, fsync, rename, fsync of the directory)."""
    write_tables_file(path, file_header(tables.layout.scenario, tables.kind, extra), tables.arrays(), mode)


def load_tables(tables: QTables, path: str | Path, numbers_may_differ: bool = False,
                data: bytes | None = None) -> dict[str, Any]:
    """Fill ``tables`` from ``path`` (or ``data``, its bytes); returns the header. Raises
    StateFileError on any mismatch (``numbers_may_differ``, ``data``: see ``read_tables_file``)."""
    header, arrays = read_tables_file(path, tables.kind, tables.layout.scenario, numbers_may_differ, data)
    path = Path(path)
    if isinstance(tables, FlatQTable):
        problem = tables.check_arrays(arrays)
        if problem:
            raise StateFileError(f"{path}: {problem}")
        tables.set_arrays(arrays)
        return header
    expected = tables.arrays()
    if set(arrays) != set(expected):
        raise StateFileError(f"{path}: tables {sorted(arrays)} do not match {sorted(expected)}")
    for k, a in arrays.items():
        if a.shape != expected[k].shape or not np.all(np.isfinite(a)):
            raise StateFileError(f"{path}: table {k} has shape {a.shape} or non-finite values; "
                                 f"expected shape {expected[k].shape}")
    tables.set_arrays(arrays)
    return header
