"""Eqs 9-11: the Object Q-Learning update, worked by hand on the lab's tables."""

import numpy as np
import pytest

from maggie_hw.decision.layout import ActionLayout
from maggie_hw.decision.learning import flat_update, oql_update, oql_value, q_update
from maggie_hw.decision.qtables import FlatQTable, ObjectQTables
from maggie_hw.scenario import parse_scenario

NONE, RELAX, FUN, SURVIVAL = 0, 1, 2, 3


def idx(lab, obj, state):
    return lab.object_index(obj), lab.state_index(obj, state)


def local(lab, action):
    return lab.actions[lab.action_index(action)].local


@pytest.fixture
def tables(lab):
    return ObjectQTables(ActionLayout(lab), initial_q=1.0)


def setq(lab, tables, inner, obj, state, action, value):
    o, s = idx(lab, obj, state)
    tables.tables[o][inner, s, local(lab, action)] = value


def test_eq1_q_update():
    # (1 - 0.3) * 1 + 0.3 * (-0.56 + 0.8 * 0.9) ... r = -1.28, V = 0.9
    assert q_update(1.0, -1.28, 0.9, 0.3, 0.8) == pytest.approx(0.532)


def test_all_q_start_at_initial_value(lab, tables):
    assert all(np.all(t == 1.0) for t in tables.tables)


def test_max_over_empty_action_set_is_zero(lab, tables):
    o, s = idx(lab, "music", "not_listening")
    assert tables.best(o, FUN, s) == 0.0
    # listening has dance: its initial Q
    o, s = idx(lab, "music", "listening")
    assert tables.best(o, FUN, s) == 1.0


def test_best_ignores_infeasible_entries(lab, tables):
    # play is infeasible at near_on: a huge value there must not count in the max
    setq(lab, tables, FUN, "player", "near_on", "play", 99.0)
    setq(lab, tables, FUN, "player", "near_on", "stop", 0.25)
    setq(lab, tables, FUN, "player", "near_on", "idle", 0.5)
    o, s = idx(lab, "player", "near_on")
    assert tables.best(o, FUN, s) == 0.5


def test_oql_go_to_player_from_the_dock(lab, tables):
    """go_to_player: (none; far, not_listening, plugged) -> (fun; near_off, not_listening, unplugged)."""
    before = (0, 1, 1)      # far, not_listening, plugged
    after = (1, 1, 0)       # near_off, not_listening, unplugged
    setq(lab, tables, FUN, "player", "near_off", "play", 2.0)
    setq(lab, tables, FUN, "player", "near_off", "idle", 0.5)      # max player(s') = 2.0
    setq(lab, tables, FUN, "dock", "unplugged", "charge", 0.4)     # max dock(s') = 0.4
    setq(lab, tables, NONE, "dock", "plugged", "remain", 1.5)      # max dock(s) = 1.5
    # music: not_listening both times, empty action set: 0 - 0
    # V = 2.0 + (0 - 0) + (0.4 - 1.5) = 0.9
    go = lab.action_index("go_to_player")
    assert oql_value(tables, 0, NONE, before, FUN, after) == pytest.approx(0.9)
    q0, q1 = oql_update(tables, go, NONE, before, -1.28, FUN, after, alpha=0.3, gamma=0.8)
    # (1 - 0.3) * 1 + 0.3 * (-1.28 + 0.8 * 0.9) = 0.7 - 0.168
    assert (q0, q1) == (1.0, pytest.approx(0.532))
    assert tables.tables[0][NONE, 0, local(lab, "go_to_player")] == pytest.approx(0.532)


def test_collateral_term_nonzero_for_object_whose_state_did_not_change(lab, tables):
    """idle keeps every object state; only the inner state changes (none -> fun)."""
    s = (1, 1, 0)           # near_off, not_listening, unplugged, before and after
    setq(lab, tables, FUN, "player", "near_off", "play", 1.2)      # max player(fun) = 1.2
    setq(lab, tables, FUN, "dock", "unplugged", "charge", 3.0)     # dock: 3.0 (fun) - 1.0 (none)
    idle = lab.action_index("idle")
    # V = 1.2 + (0 - 0) + (3.0 - 1.0) = 3.2
    assert oql_value(tables, 0, NONE, s, FUN, s) == pytest.approx(3.2)
    # without the collateral sum: V = 1.2
    assert oql_value(tables, 0, NONE, s, FUN, s, collateral=False) == pytest.approx(1.2)
    _, q1 = oql_update(tables, idle, NONE, s, -0.4, FUN, s, alpha=0.3, gamma=0.8)
    # 0.7 * 1 + 0.3 * (-0.4 + 0.8 * 3.2) = 0.7 + 0.648
    assert q1 == pytest.approx(1.348)


def test_update_touches_only_the_acting_objects_entry(lab, tables):
    snapshot = [t.copy() for t in tables.tables]
    dance = lab.action_index("dance")
    oql_update(tables, dance, FUN, (2, 0, 0), 5.0, NONE, (2, 0, 0), 0.3, 0.8)
    changed = [np.argwhere(a != b).tolist() for a, b in zip(snapshot, tables.tables)]
    assert changed == [[], [[FUN, 0, 0]], []]


SINGLE = """
[scenario]
name = "single"
[wellbeing]
ideal = 5.0
secure = 2.0
[motivations]
activation = 1.0
order = ["m"]
[drives.d]
motivation = "m"
weight = 1.0
growth_per_minute = 1.0
saturation = 5.0
[objects.box]
states = ["a", "b", "c"]
[objects.box.actions.x]
from = ["a", "b"]
duration_s = 1
to = "b"
[objects.box.actions.y]
from = ["b", "c"]
duration_s = 1
to = "c"
[objects.box.actions.z]
from = ["a", "c"]
duration_s = 1
to = "a"
"""


def test_single_object_oql_is_plain_q_learning():
    scenario = parse_scenario(SINGLE)
    layout = ActionLayout(scenario)
    obj_tables = ObjectQTables(layout, 1.0)
    flat = FlatQTable(layout, 1.0)
    rng = np.random.default_rng(7)
    for _ in range(500):
        state = (int(rng.integers(3)),)
        feasible = layout.feasible(state)
        action = feasible[int(rng.integers(len(feasible)))]
        nxt = (int(rng.integers(3)),)
        inner, inner2 = int(rng.integers(2)), int(rng.integers(2))
        r, alpha = float(rng.normal()), float(rng.uniform(0.05, 0.5))
        a = oql_update(obj_tables, action, inner, state, r, inner2, nxt, alpha, 0.8)
        b = flat_update(flat, action, inner, state, r, inner2, nxt, alpha, 0.8)
        assert a == b
    # same numbers in the same places (one object: the joint state is the object state)
    assert np.array_equal(obj_tables.tables[0], flat.dense()[:, :, :])
