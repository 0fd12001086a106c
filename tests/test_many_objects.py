"""Worlds with many objects: the generated families, and a decision step whose fast paths
(collateral sums kept up to date, feasible sets moved by what changed, selection over
arrays, a sparse flat table) give the same numbers as the plain equations."""

import numpy as np
import pytest

from maggie_hw.cli import main
from maggie_hw.decision.layout import ActionLayout, FeasibleTracker
from maggie_hw.decision.learning import oql_update, q_update
from maggie_hw.decision.policies import FlatQPolicy, ObjectQPolicy
from maggie_hw.decision.qtables import FlatQTable, ObjectQTables
from maggie_hw.decision.selection import (
    boltzmann_choice,
    boltzmann_choice_array,
    boltzmann_probabilities,
    boltzmann_probabilities_array,
    temperature,
    temperature_array,
)
from maggie_hw.runs.many import simulate
from maggie_hw.scenario import load_scenario, parse_scenario
from maggie_hw.scenario.families import generate


@pytest.fixture(scope="module")
def worlds():
    return {(f, n): parse_scenario(generate(f, n), source=f"<{f} {n}>")
            for f, n in (("distractors", 200), ("docks", 30), ("distractors", 3))}


def test_generated_families_validate_and_load_from_a_file(tmp_path, capsys):
    for family in ("distractors", "docks"):
        path = tmp_path / f"{family}.toml"
        assert main(["scenario", "generate", "--family", family, "--count", "12", "-o", str(path)]) == 0
        s = load_scenario(path)
        assert len(s.objects) == 15 and len(s.actions) == 7 + 2 * 12
        assert main(["scenario", str(path)]) == 0
    docks = load_scenario(tmp_path / "docks.toml")
    # every skill that moves the base unplugs every dock
    go = docks.actions[docks.action_index("go_to_player")]
    unplugged = {(t.obj, t.to) for t in go.collateral}
    assert all((docks.object_index(f"dock{k}"), 0) in unplugged for k in range(1, 13))
    with pytest.raises(SystemExit) as missing:               # argparse: --count is required
        main(["scenario", "generate", "--family", "docks"])
    assert missing.value.code == 2 and "--count" in capsys.readouterr().err
    for count in ("-3", "0"):                                # refused on the command line
        with pytest.raises(SystemExit) as refused:
            main(["scenario", "generate", "--family", "docks", "--count", count])
        assert refused.value.code == 2
        assert f"--count: expected a whole number >= 1, got {count}" in capsys.readouterr().err


def random_states(layout, rng):
    return tuple(int(rng.integers(n)) for n in layout.n_states)


def moved(states, layout, rng, k):
    """``states`` with ``k`` random objects set to random states."""
    out = list(states)
    for m in rng.choice(len(out), size=min(k, len(out)), replace=False):
        out[m] = int(rng.integers(layout.n_states[m]))
    return tuple(out)


def old_value(tables, obj, inner, states, inner_next, states_next):
    """Eq 10-11 as the sum was accumulated before, term by term in floating point."""
    value = tables.best(obj, inner_next, states_next[obj])
    for m in range(len(states)):
        if m != obj:
            value += tables.best(m, inner_next, states_next[m]) - tables.best(m, inner, states[m])
    return value


@pytest.mark.parametrize("world", [("distractors", 200), ("docks", 30), ("distractors", 3)])
def test_kept_collateral_sums_give_the_plain_update_bit_for_bit(worlds, world):
    scenario = worlds[world]
    layout = ActionLayout(scenario)
    rng = np.random.default_rng(11)
    fast = ObjectQPolicy(layout, 1.0)
    plain = ObjectQTables(layout, 1.0)
    start = {k: rng.normal(size=a.shape) for k, a in fast.tables.arrays().items()}
    fast.tables.set_arrays(start)
    plain.set_arrays(start)
    states = random_states(layout, rng)
    for step in range(600):
        feasible = layout.feasible(states)
        action = feasible[int(rng.integers(len(feasible)))]
        # mostly a few objects change; now and then the world jumps (a restart, events)
        nxt = moved(states, layout, rng, int(rng.integers(0, 4)))
        if step % 97 == 0:
            states = random_states(layout, rng)
            feasible = layout.feasible(states)
            action = feasible[int(rng.integers(len(feasible)))]
        inner, inner_next = int(rng.integers(layout.n_inner)), int(rng.integers(layout.n_inner))
        r, alpha = float(rng.normal()), float(rng.uniform(0.05, 0.5))
        obj = layout.action_obj[action]
        before = old_value(plain, obj, inner, states, inner_next, nxt)
        a = fast.learn(action, inner, states, r, inner_next, nxt, alpha, 0.8)
        b = oql_update(plain, action, inner, states, r, inner_next, nxt, alpha, 0.8)
        assert a == b                                       # the same numbers, exactly
        # and within rounding of the sum as it was accumulated before
        q_old = q_update(a[0], r, before, alpha, 0.8)
        assert abs(q_old - a[1]) <= 1e-12 * max(1.0, abs(q_old))
        states = nxt
    assert all(np.array_equal(x, y) for x, y in zip(fast.tables.tables, plain.tables))


def test_selection_over_arrays_is_eq_15_and_16(worlds):
    scenario = worlds[("distractors", 200)]
    layout = ActionLayout(scenario)
    rng = np.random.default_rng(5)
    policy = ObjectQPolicy(layout, 1.0)
    policy.tables.set_arrays({k: rng.normal(scale=3.0, size=a.shape)
                              for k, a in policy.tables.arrays().items()})
    tracker = FeasibleTracker(layout)
    states = random_states(layout, rng)
    agree = 0
    for _ in range(300):
        states = moved(states, layout, rng, int(rng.integers(0, 5)))
        feasible = tracker.array(states)
        assert tuple(feasible.tolist()) == layout.feasible(states)
        inner = int(rng.integers(layout.n_inner))
        q = policy.values_array(inner, states, feasible)
        ql = policy.values(inner, states, feasible.tolist())
        assert q.tolist() == ql
        t, ta = temperature(ql, 10.0, 0.01), temperature_array(q, 10.0, 0.01)
        assert abs(t - ta) <= 1e-12 * t
        p = boltzmann_probabilities(ql, t)
        assert np.allclose(boltzmann_probabilities_array(q, t), p, rtol=1e-12, atol=1e-15)
        u = float(rng.random())
        edges = np.cumsum(p)
        if np.min(np.abs(edges - u)) > 1e-9:              # not on a boundary between two actions
            assert boltzmann_choice_array(q, t, u) == boltzmann_choice(ql, t, u)
            agree += 1
    assert agree > 250


def test_sparse_flat_table_holds_only_what_was_touched(worlds):
    scenario = worlds[("distractors", 200)]
    layout = ActionLayout(scenario)
    policy = FlatQPolicy(layout, 1.0)
    rng = np.random.default_rng(3)
    states = random_states(layout, rng)
    for _ in range(200):
        feasible = layout.feasible(states)
        action = feasible[int(rng.integers(len(feasible)))]
        nxt = moved(states, layout, rng, 2)
        r = float(rng.normal())
        expected = q_update(policy.tables.get(1, states, action), r,
                            policy.tables.best(2, nxt), 0.3, 0.8)       # eqs 1-2 by hand
        policy.learn(action, 1, states, r, 2, nxt, 0.3, 0.8)
        q = policy.values_array(1, states, np.array(feasible))
        assert q.tolist() == policy.values(1, states, feasible)
        assert q[feasible.index(action)] == expected
        states = nxt
    table = policy.tables
    assert table.entries == 200 and len(table.rows) <= 200
    assert 0 < table.memory_bytes() < 200 * (8 * len(scenario.objects) + 100)
    # on a small world the sparse table is the dense one
    small = load_scenario("lab")
    sl = ActionLayout(small)
    sparse, dense = FlatQTable(sl, 1.0), np.full((sl.n_inner, sl.n_joint, sl.n_actions), 1.0)
    for _ in range(300):
        s = random_states(sl, rng)
        a = sl.feasible(s)[int(rng.integers(len(sl.feasible(s))))]
        value = float(rng.normal())
        sparse.set(2, s, a, value)
        dense[2, sl.joint_index(s), a] = value
    assert np.array_equal(sparse.dense(), dense)


def test_compare_on_the_lab_with_100_distractors_prints_its_table(tmp_path, capsys):
    path = tmp_path / "lab100.toml"
    assert main(["scenario", "generate", "--family", "distractors", "--count", "100", "-o", str(path)]) == 0
    capsys.readouterr()
    assert main(["simulate", "--scenario", str(path), "--compare", "--seeds", "1",
                 "--explore-hours", "0.2", "--exploit-hours", "0.2", "--quiet"]) == 0
    out = capsys.readouterr().out
    for policy in ("oql", "flat", "no-collateral", "random", "model-based"):
        assert f"| {policy} " in out


def test_model_based_among_distractors_makes_the_labs_own_decisions():
    """Lamps no need depends on are neither planned over nor explored: the lab with 100 of
    them is, decision for decision, the lab."""
    lab = load_scenario("lab")
    lamps = parse_scenario(generate("distractors", 100), source="<distractors 100>")
    runs = []
    for scenario in (lab, lamps):
        steps: list = []
        simulate(scenario, "model-based", 3, hours={"explore": 0.4, "exploit": 0.2}, on_step=steps.append)
        runs.append([(scenario.actions[s.decision.action].name, s.status, round(s.after.time_s, 9))
                     for s in steps])
    assert len(runs[0]) > 20 and runs[0] == runs[1]
