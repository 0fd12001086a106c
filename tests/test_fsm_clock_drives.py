"""Object machines and the skill lifecycle (transitions), the clocks, the drives model."""

import time

import pytest
from transitions import MachineError

from maggie_hw.clock import ManualClock, ScaledClock
from maggie_hw.decision.drives import Drives
from maggie_hw.fsm.diagrams import machines_page
from maggie_hw.fsm.objects import ObjectMachines
from maggie_hw.fsm.skill import SkillRun


def test_object_machines_come_from_the_scenario(lab, glass):
    m = ObjectMachines(lab)
    assert m.state_names() == {"player": "far", "music": "not_listening", "dock": "plugged"}
    assert m.perceive(0, "near_on") and not m.perceive(0, "near_on")
    assert m.state_vector() == (2, 1, 1)
    assert not hasattr(m.models[0], "to_far")          # auto_transitions off
    with pytest.raises(MachineError):
        m.models[0].trigger("perceive_near_on")       # already there: no self-transition
    g = ObjectMachines(glass)
    assert [x.state for x in g.models] == ["on_table", "standing"]


def test_an_object_machine_allows_only_the_changes_its_scenario_makes(lab, glass):
    """Declared from the scenario's changes of the world: the glass goes on_table -> held_empty
    (grasp) -> held_full (fill) -> held_empty (drink), and back on the table from either; never
    from the table straight to full. In the lab every move is some change (its machines forbid
    nothing: each of the player's three states is reached from the other two)."""
    from maggie_hw.errors import ImpossibleTransition
    from maggie_hw.fsm.objects import world_moves

    assert world_moves(glass)[0] == {(0, 1), (1, 2), (2, 1), (1, 0), (2, 0)}
    g = ObjectMachines(glass)
    with pytest.raises(ImpossibleTransition, match="glass: on_table -> held_full is no change"):
        g.perceive(0, "held_full")
    assert g.models[0].state == "on_table" and g.changes == 0
    assert g.perceive(0, "held_empty") and g.perceive(0, "held_full") and g.perceive(0, "on_table")
    g.sync_index(0, 2)                                  # where the sensors say, no transition
    assert g.models[0].state == "held_full" and g.changes == 4
    assert all(len(m) == n * (n - 1) for m, n in zip(world_moves(lab), (3, 2, 2)))


def test_skill_lifecycle_effects_only_on_success():
    calls = []
    run = SkillRun("dance", on_success=lambda: calls.append(1))
    run.launch()
    run.reach_goal()
    assert run.state == "succeeded" and calls == [1] and run.effects_applied == 1
    with pytest.raises(MachineError):
        run.reach_goal()                               # applied once, never twice
    for end in ("fail", "cancel"):
        calls.clear()
        run = SkillRun("dance", on_success=lambda: calls.append(1))
        run.launch()
        getattr(run, end)(reason="board BASE lost")
        assert run.done and run.reason == "board BASE lost" and calls == []
        with pytest.raises(MachineError):
            run.reach_goal()
    run = SkillRun("play")
    run.refuse(reason="not feasible")
    assert run.state == "rejected" and run.reason == "not feasible"
    with pytest.raises(MachineError):
        run.launch()


def test_trigger_names_do_not_clash_with_actions(lab):
    triggers = set(SkillRun("x").machine.events)
    assert not triggers & {a.name for a in lab.actions}
    assert not triggers & {"start", "stop"}


def test_shipped_diagrams_are_current(lab):
    from pathlib import Path
    page = (Path(__file__).parent.parent / "docs" / "machines.md").read_text()
    assert page == machines_page(lab)
    assert "running --> succeeded: reach_goal" in page and "far --> near_off: perceive_near_off" in page


def test_manual_clock_steps_exactly():
    c = ManualClock(scale=100.0)
    c.advance(50.0)
    assert c.now() == 50.0 and c.bus_now() == 0.5
    import queue
    q = queue.SimpleQueue()
    assert c.get(q, 7.0) is None and c.now() == 57.0
    q.put(1)
    assert c.get(q, 7.0) == 1 and c.now() == 57.0
    c.sleep(3.0)
    assert c.now() == 60.0


def test_scaled_clock_runs_faster_than_the_wall():
    c = ScaledClock(1000.0)
    w0 = time.monotonic()
    t0 = c.now()
    c.sleep(50.0)                                     # 50 robot-s = 50 ms wall
    robot = c.now() - t0
    wall = time.monotonic() - w0                      # brackets the robot interval
    assert 50.0 <= robot <= 1000.0 * wall
    with pytest.raises(ValueError):
        ScaledClock(0)


def test_drives_advance_piecewise_like_the_world(lab):
    """boredom 4/min saturates at 30 (7.5 min); calm 2/min; energy read off the battery."""
    d = Drives(lab)
    pieces = []
    d.advance(0.0, 600.0, [90.0], lambda a, b, h: pieces.append((a, b, h)))
    assert d.values([90.0]) == pytest.approx((30.0, 20.0, 4.0))
    assert [p[2] for p in pieces] == pytest.approx([450.0, 150.0])     # split at the saturation
    d.satisfy(0, 600.0)
    d.advance(600.0, 900.0, [90.0])
    assert d.values([90.0])[0] == 0.0                                 # 5 min satisfaction time
    d.advance(900.0, 960.0, [90.0])
    assert d.values([90.0])[0] == pytest.approx(4.0)
    assert d.values([100.0])[2] == 0.0 and d.values([0.0])[2] == 40.0
