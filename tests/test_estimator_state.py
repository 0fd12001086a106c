"""What the estimator keeps: bounded in time, and a state from which it goes on exactly.

A robot that lives for a year restarts from a snapshot of what its estimator holds, never by
sorting every skill it ever lived again; and what it holds must not grow with its age."""

import json
from dataclasses import replace

import pytest
from record_helpers import lived

from maggie_hw.decision.observation import Experience, Observation
from maggie_hw.planning.estimator import Estimator
from maggie_hw.scenario import load_scenario


def shifted(records: list[Experience], by: float) -> list[Experience]:
    """The records ``by`` seconds later (a second world lived after the first)."""
    def moved(o: Observation) -> Observation:
        return replace(o, time_s=o.time_s + by)
    return [replace(e, before=moved(e.before), after=moved(e.after),
                    readings=tuple((lv, t + by, y) for lv, t, y in e.readings), follows=False if k == 0
                    else e.follows) for k, e in enumerate(records)]


@pytest.fixture(scope="module")
def moved_robot():
    """Three hours in the noisy lab, then three in another lab (the robot moved): records
    with readings, failures by themselves, and changes for the estimator to find."""
    first = lived("lab_real", "lab", 3.0, seed=2)
    second = lived("lab_elsewhere", "lab", 3.0, seed=2)
    return first + shifted(second, first[-1].after.time_s + 60.0)


def test_an_estimator_restored_from_its_state_goes_on_exactly(moved_robot):
    """Its state, through JSON as a snapshot keeps it, taken anywhere in a life: the restored
    estimator's estimates, changes found and state are the original's, bit for bit, at every
    later record."""
    lab = load_scenario("lab")
    whole = Estimator(lab)
    cut = 0
    while not whole.changes or not cut % 64:         # after a change, between two forgettings
        whole.add(moved_robot[cut])
        cut += 1
        if cut % 20 == 0:
            whole.estimates()                        # the changes are found as it estimates
    assert cut < len(moved_robot) - 50
    restored = Estimator(lab)
    restored.restore(json.loads(json.dumps(whole.state())))
    assert restored.state() == whole.state()
    for k, record in enumerate(moved_robot[cut:]):
        whole.add(record)
        restored.add(record)
        if k % 40 == 0:
            assert restored.estimates().items == whole.estimates().items
    assert restored.estimates().items == whole.estimates().items
    assert whole.changes and restored.changes == whole.changes          # the move was found
    assert json.dumps(restored.state()) == json.dumps(whole.state())


def short_memory(memory_h: float, horizon_h: float, window_h: float):
    lab = load_scenario("lab")
    mb = replace(lab.personality.model_based, memory_h=memory_h, readings_horizon_h=horizon_h,
                 change_window_h=window_h)
    return replace(lab, personality=replace(lab.personality, model_based=mb))


def test_what_the_estimator_keeps_is_bounded_in_time(moved_robot):
    """Every measurement it kept grew a list for good: a robot living for months held all of
    them in memory and would have in its snapshot. Now a measurement older than memory_h is
    forgotten, and a level's readings older than its fits and tests of change look (horizon
    and window): after six hours with a memory of one, it holds no more than after two."""
    prior = short_memory(1.0, 0.5, 0.25)
    est = Estimator(prior)
    size_at = {}
    for record in moved_robot:
        est.add(record)
        hours = int(record.after.time_s // 3600)
        size_at[hours] = len(json.dumps(est.state()))
    oldest = est.now - 1.0 * 3600 - 64 * 600          # forgotten every 64 records (< 10 min each)
    kept = est.state()["samples"]
    assert all(x[0] >= oldest for lists in kept.values() for _, xs in lists for x in xs)
    for track in est.state()["tracks"]:
        assert all(seg["start"] >= est.now - 0.75 * 3600 - 64 * 600 for seg in track["closed"])
    assert max(size_at.values()) < 2 * size_at[2], size_at
    assert est.estimates().items                       # it still estimates every number
    unbounded = Estimator(short_memory(0.0, 0.0, 0.25))   # 0: keep all, as calibrate does
    for record in moved_robot:
        unbounded.add(record)
    assert len(json.dumps(unbounded.state())) > 2 * size_at[max(size_at)]
