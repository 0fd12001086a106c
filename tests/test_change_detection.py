"""Changes worth reporting: a number's change is one only when it is both statistically solid
under the robot's own noise and large enough to act on (``change_min``, 10 % of the larger
value) — none in 50 robot-hours of the unchanging lab in the simulator, none of its rates on
a time-scaled robot; a 20 % step in the dance's drain found within 1.5 robot-hours of it."""

from __future__ import annotations

import contextlib
import io
import json

import pytest

from maggie_hw.cli import main
from maggie_hw.planning.estimator import Estimator
from maggie_hw.planning.number_fits import NumberFits
from maggie_hw.runs.many import simulate
from maggie_hw.scenario import parse_scenario

from conftest import lab_text
from service_helpers import run_to_end, write_config

STEP_AT_H = 20.0
FOUND_WITHIN_H = 1.5            # docs/results.md states it (bench/false_alarms.py measures it)
STEPPED = lab_text() + f"""
[[drift]]
at_hours = {STEP_AT_H}

[drift.set]
"objects.music.actions.dance.level_rates.battery" = -3.6
"""


def test_a_change_is_reported_only_if_solid_and_large_enough(lab):
    """Worked by hand, change_z 4 and change_min 0.1 (the lab's): a rate 0.03335 against
    0.03332 (standard errors 1e-6, 50 runs each) differs by 30 standard errors but by 0.09 %:
    no change; exact rates 0.05 against 0.06 (16.7 % of 0.06): a change; 1.0 against 1.3
    (23 %) with standard errors of 0.5 (0.42 of their combined error): no change."""
    fits = NumberFits(Estimator(lab))
    assert not fits.worth_reporting((0.03332, 1e-6, 50), (0.03335, 1e-6, 50))
    assert fits.worth_reporting((0.06, 0.0, 10), (0.05, 0.0, 10))
    assert not fits.worth_reporting((0.0545, 0.0, 10), (0.05, 0.0, 10))     # 8.3 %: too small
    assert not fits.worth_reporting((1.3, 0.5, 10), (1.0, 0.5, 10))


def test_a_windows_lengths_are_compared_by_their_median():
    """Lengths 5, 6, 7 s and one of 30 s (the robot's lag): median 6.5 s, deviations from it
    0.5, 0.5, 1.5, 23.5, their median 1.0, so a standard error of 1.2533 x 1.4826 x 1.0 / 2
    = 0.92907 s — where the mean would be 12 s, its error 6 s."""
    from maggie_hw.planning.number_fits import _robust
    median, se, n = _robust([5.0, 30.0, 6.0, 7.0])
    assert (median, n) == (6.5, 4) and se == pytest.approx(0.92907, rel=1e-4)
    assert _robust([4.0]) == (4.0, float("inf"), 1) and _robust([]) is None


def test_fifty_robot_hours_of_the_unchanging_lab_report_no_change(lab):
    r = simulate(lab, "model-based", 11, hours={"explore": 1.0, "exploit": 49.0})
    assert r.agent is not None
    estimator = r.agent.policy.planner.estimator
    assert estimator.records > 900                   # it looked, every 20 skills, for 50 h
    assert estimator.changes == []


@pytest.mark.parametrize("seed", [0, 1])
def test_a_twenty_percent_step_in_the_dances_drain_is_found_within_its_delay(lab, seed):
    """The dance drains -3.6 %/min from hour 20 (-3.0 before): the battery's rates are found
    changed after the step and within 1.5 robot-hours of it, and nothing before it."""
    world = parse_scenario(STEPPED, source="<the lab, its dance stepped>")
    r = simulate(world, "model-based", seed, hours={"explore": 1.0, "exploit": STEP_AT_H + 5.0}, prior=lab)
    assert r.agent is not None
    found = [(c.time_s / 3600.0, c.key) for c in r.agent.policy.planner.estimator.changes]
    assert [h for h, _ in found if h < STEP_AT_H] == []
    first = min(h for h, _ in found)
    assert STEP_AT_H < first <= STEP_AT_H + FOUND_WITHIN_H, found
    assert dict(found)[first] == "levels.battery"


def test_a_time_scaled_robot_of_the_unchanging_lab_reports_no_change_of_its_rates(tmp_path):
    """The robot's own path: timing that jitters made the exact lab's battery rates 1-3 %
    apart from window to window, and calibrate listed 18 "changes" of them in 8 robot-hours.
    A time-scaled maggied (oql: the estimator is calibrate's, whatever the policy) lives the
    unchanging lab; calibrate's JSON of its state lists no change of a level's rates. (A
    skill's length is its world's plus the robot's own lag, which a loaded machine changes:
    that is a change of what the robot lives, said as one — docs/results.md.)"""
    config = write_config(tmp_path, time_scale="1000", snapshot_every="500")
    done = run_to_end(config, "--hours", "8", timeout=600)
    assert done.returncode == 0, done.stderr
    with contextlib.redirect_stdout(io.StringIO()) as said:
        assert main(["calibrate", str(tmp_path / "state"), "--json", "-o", str(tmp_path / "lab.toml")]) == 0
    report = json.loads(said.getvalue())
    assert report["steps"] > 200
    rates = [c for c in report["changes"] if c["key"].startswith("levels.")]
    assert rates == []
