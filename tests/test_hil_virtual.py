"""Smoke tests of the time-scaled stack on real threads (python-can's Notifier, send_periodic,
the boards' physics thread) over the virtual bus, and of ``maggie run``. They assert outcomes
only, never timings: the exact behaviour is checked on the manual clock (test_robot_stack)."""

import json

import can

from maggie_hw.cli import main
from maggie_hw.loop.experiment import run_protocol
from maggie_hw.runs.registry import policy_factory
from maggie_hw.vocabulary import OUTCOMES, SUCCEEDED

from conftest import hil


def test_time_scaled_learning_session(lab):
    steps = []
    with hil(lab, scale=1000, seed=0) as (env, hw):
        result = run_protocol(lab, policy_factory("oql"), 0, env, hours={"explore": 1.0, "exploit": 0.5},
                              on_step=steps.append)
        drops = env.drivers.drops.snapshot()
    assert result.phases["explore"].decisions > 30 and result.phases["exploit"].decisions > 10
    assert all(s.status in OUTCOMES for s in steps)
    assert sum(s.status == SUCCEEDED for s in steps) > len(steps) / 2
    assert result.agent.updates > 40 and drops == {}


def test_maggie_run_json(capsys):
    code = main(["run", "--hours", "0.2", "--time-scale", "1000", "--seed", "3", "--json", "--quiet"])
    assert code == 0
    out = json.loads(capsys.readouterr().out)
    assert out["scenario"] == "lab" and out["seeds"] == 1 and out["bus"] == "virtual"
    (result,) = out["results"]
    assert result["policy"] == "oql" and set(result["phases"]) == {"explore", "exploit"}
    for m in result["phases"].values():
        assert 0.0 <= m["secure_fraction"] <= 1.0 and m["decisions"] >= 1
    assert out["dropped_frames"] == {}


def test_maggie_run_logs_frames(tmp_path, capsys):
    log = tmp_path / "frames.asc"
    assert main(["run", "--hours", "0.05", "--time-scale", "1000", "--quiet", "--can-log", str(log)]) == 0
    frames = list(can.LogReader(str(log)))
    ids = {f.arbitration_id for f in frames}
    assert 0x701 in ids and 0x202 in ids and 0x182 in ids      # sent and received both


def test_maggie_run_rejects_a_bad_bus(capsys):
    assert main(["run", "-i", "nosuchinterface", "-c", "x", "--quiet"]) == 2
    assert "cannot open the CAN bus" in capsys.readouterr().err
