"""Q-tables on disk: round trip, and clear refusals of foreign, corrupt or mismatched files."""

import json

import numpy as np
import pytest

from maggie_hw.decision.layout import ActionLayout
from maggie_hw.decision.qtables import FlatQTable, ObjectQTables, load_tables, save_tables
from maggie_hw.errors import StateFileError


def filled(lab):
    t = ObjectQTables(ActionLayout(lab), 1.0)
    rng = np.random.default_rng(0)
    for a in t.tables:
        a[...] = rng.normal(size=a.shape)
    return t


def test_round_trip(lab, tmp_path):
    t = filled(lab)
    save_tables(t, tmp_path / "q.npz", extra={"updates": 42})
    fresh = ObjectQTables(ActionLayout(lab), 1.0)
    header = load_tables(fresh, tmp_path / "q.npz")
    assert header["updates"] == 42 and header["scenario"] == "lab"
    assert all(np.array_equal(a, b) for a, b in zip(t.tables, fresh.tables))
    assert not list(tmp_path.glob(".*tmp"))              # the temp file was renamed away


def test_other_scenario_is_refused(lab, glass, tmp_path):
    save_tables(filled(lab), tmp_path / "q.npz")
    with pytest.raises(StateFileError, match="written for scenario 'lab'"):
        load_tables(ObjectQTables(ActionLayout(glass), 1.0), tmp_path / "q.npz")


def test_other_kind_is_refused(lab, tmp_path):
    save_tables(filled(lab), tmp_path / "q.npz")
    with pytest.raises(StateFileError, match="this needs a flat Q-table of policy flat"):
        load_tables(FlatQTable(ActionLayout(lab), 1.0), tmp_path / "q.npz")


def test_truncated_and_foreign_files_are_refused(lab, tmp_path):
    path = tmp_path / "q.npz"
    save_tables(filled(lab), path)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    target = ObjectQTables(ActionLayout(lab), 1.0)
    with pytest.raises(StateFileError, match=str(path)):
        load_tables(target, path)
    path.write_bytes(b"not a table at all")
    with pytest.raises(StateFileError, match="not a readable Q-table file"):
        load_tables(target, path)
    assert np.all(target.tables[0] == 1.0)               # nothing half-loaded


def test_version_mismatch_is_refused(lab, tmp_path):
    path = tmp_path / "q.npz"
    t = filled(lab)
    header = {"format": "maggie-hw-qtables", "version": 99, "kind": "object",
              "scenario": "lab", "scenario_digest": lab.digest}
    np.savez(path, header=np.frombuffer(json.dumps(header).encode(), dtype=np.uint8), **t.arrays())
    with pytest.raises(StateFileError, match="format version 99"):
        load_tables(ObjectQTables(ActionLayout(lab), 1.0), path)
