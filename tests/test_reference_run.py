"""``runs.reference``: the paper's run written out top to bottom is the fast path's run."""

import numpy as np
import pytest

from maggie_hw.runs.many import simulate
from maggie_hw.runs.reference import reference_oql
from maggie_hw.scenario import load_scenario, parse_scenario, scenario_text

HOURS = {"explore": 1.5, "exploit": 0.5}


def drifting_within(hours: float):
    """lab_drift with its drift at ``hours`` (it is at 24 h, past the end of these runs)."""
    text, source = scenario_text("lab_drift")
    assert "at_hours = 24.0" in text
    return parse_scenario(text.replace("at_hours = 24.0", f"at_hours = {hours}"), source=source)


@pytest.mark.parametrize("world", ["lab", "lab_real", "lab_field", "lab_drift at 1 h"])
@pytest.mark.parametrize("seed", [3, 11])
def test_the_reference_run_is_the_fast_paths_number_for_number(world, seed):
    """The same decisions, the same phase integrals and the same tables, bit for bit, on the
    exact lab and on worlds that vary, read through a gauge and drift (lab_drift's own drift
    is at 24 h, after these 2 h: here it drifts at 1 h, and the run is not the one it would
    be without the drift)."""
    scenario = drifting_within(1.0) if world == "lab_drift at 1 h" else load_scenario(world)
    fast = simulate(scenario, "oql", seed, hours=HOURS)
    if world == "lab_drift at 1 h":
        undrifted = simulate(drifting_within(100.0), "oql", seed, hours=HOURS)
        assert undrifted.phases != fast.phases                     # it did drift within the run
    metrics, tables = reference_oql(scenario, seed, hours=HOURS)
    assert metrics == fast.phases
    assert fast.phases["explore"].decisions > 50 and fast.phases["exploit"].decisions > 10
    assert fast.agent is not None and fast.agent.policy.tables is not None
    assert np.array_equal(tables.flat, fast.agent.policy.tables.flat)
    assert not np.all(tables.flat == scenario.personality.initial_q)      # it learned
