"""The robot stack over CAN and the fast simulator describe the same robot: on the same
scenario, policy and seeds their secure-area time agrees within sampling error."""

import math

from maggie_hw.robot.session import run_on_virtual_lab
from maggie_hw.sim.experiment import run_protocol

SEEDS = 6
HOURS = {"explore": 1.0, "exploit": 1.0}


def welch_t(a, b):
    ma, mb = sum(a) / len(a), sum(b) / len(b)
    va = sum((x - ma) ** 2 for x in a) / (len(a) - 1)
    vb = sum((x - mb) ** 2 for x in b) / (len(b) - 1)
    return (ma - mb) / math.sqrt(va / len(a) + vb / len(b))


def test_can_stack_and_simulator_agree_on_secure_area_time(lab):
    sim = [run_protocol(lab, "oql", s, hours=HOURS) for s in range(SEEDS)]
    can_runs = [run_on_virtual_lab(lab, "oql", s, HOURS, time_scale=2000) for s in range(SEEDS)]
    for phase in ("explore", "exploit"):
        a = [r.phases[phase].secure_fraction for r in can_runs]
        b = [r.phases[phase].secure_fraction for r in sim]
        assert abs(welch_t(a, b)) < 3.0, (phase, a, b)
        # the runs are different runs, not replays: they are not all identical
        assert a != b
