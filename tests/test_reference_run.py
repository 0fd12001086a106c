"""``runs.reference``: the paper's run written out top to bottom is the fast path's run."""

import numpy as np
import pytest

from maggie_hw.runs.many import simulate
from maggie_hw.runs.reference import reference_oql
from maggie_hw.scenario import load_scenario

HOURS = {"explore": 1.5, "exploit": 0.5}


@pytest.mark.parametrize("world", ["lab", "lab_real", "lab_field", "lab_drift"])
@pytest.mark.parametrize("seed", [3, 11])
def test_the_reference_run_is_the_fast_paths_number_for_number(world, seed):
    """The same decisions, the same phase integrals and the same tables, bit for bit, on the
    exact lab and on worlds that vary, read through a gauge and drift."""
    scenario = load_scenario(world)
    fast = simulate(scenario, "oql", seed, hours=HOURS)
    metrics, tables = reference_oql(scenario, seed, hours=HOURS)
    assert metrics == fast.phases
    assert fast.phases["explore"].decisions > 50 and fast.phases["exploit"].decisions > 10
    assert fast.agent is not None and fast.agent.policy.tables is not None
    assert np.array_equal(tables.flat, fast.agent.policy.tables.flat)
    assert not np.all(tables.flat == scenario.personality.initial_q)      # it learned
