"""Numbers the robot can stand behind: estimates from the robot's own path — over the CAN
stack in lockstep, on worlds drawn at random that the robot is not told of — with intervals
that hold, and no wider than the estimates' spread from log to log warrants."""

from __future__ import annotations

import contextlib
import io
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import pytest
from random_worlds import random_lab

from maggie_hw.planning.estimator import Estimator
from maggie_hw.scenario import parse_scenario

LOGS = 20
HOURS = "1.5"                # of each phase: 3 robot-hours a log


def lockstep_calibration(args: tuple[int, str]) -> dict:
    """A lockstep run of the CAN stack in random world ``seed``, the robot told the lab, and
    calibrate's JSON of its decision log (against the lab) — the commands as a user runs them,
    in a worker process."""
    from maggie_hw.cli import main
    seed, where = args
    world = Path(where) / f"world{seed}.toml"
    world.write_text(random_lab(seed))
    log = Path(where) / f"lockstep{seed}.sqlite"
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()) as err:
        assert main(["run", "--scenario", str(world), "--prior", "lab", "--policy", "random", "--lockstep",
                     "--hours", HOURS, "--seed", str(seed), "--quiet", "--json",
                     "--decision-log", str(log)]) == 0, err.getvalue()
    return calibrated(log)


def calibrated(log: Path) -> dict:
    """What ``maggie calibrate LOG --scenario lab --json`` says of the numbers (as its own
    functions compute them: the changes it lists besides are not needed here)."""
    from maggie_hw.scenario import load_scenario
    from maggie_hw.service.readers.calibrate import calibrate, read_log
    lab = load_scenario("lab")
    return {"numbers": [{"key": c.estimate.key, "measured": c.estimate.measured, "ci95": c.estimate.ci}
                        for c in calibrate(lab, read_log(log, lab).records)]}


@pytest.fixture(scope="module")
def calibrations(tmp_path_factory):
    where = tmp_path_factory.mktemp("robot-path")
    with ProcessPoolExecutor(2) as pool:
        return list(pool.map(lockstep_calibration, [(seed, str(where)) for seed in range(LOGS)]))


def test_each_true_number_is_inside_its_interval_on_the_robots_path(calibrations):
    """On the robot's path the intervals ignored what it adds: an exact world's drains read in
    0.01 % steps came out 0.4 % off with intervals a thousandth wide, its noise ten
    micro-percent, 4 of 8 true numbers outside. Over 20 lockstep logs of random worlds (a noisy
    gauge, skills that vary and fail, every number drawn), the robot told the lab: each true
    number is inside calibrate's 95 % interval in at least 90 % of the (number, log) pairs,
    and in at least 16 of the 20 logs for every number; every estimate inside its own."""
    inside: dict[str, list[bool]] = {}
    for seed, out in enumerate(calibrations):
        truth = {e.key: e.prior for e in Estimator(parse_scenario(random_lab(seed)), 0.0).fit([]).items}
        for n in out["numbers"]:
            ci = n["ci95"]
            if ci is None or n["measured"] is None or n["key"] not in truth:
                continue
            inside.setdefault(n["key"], []).append(ci[0] - 1e-9 <= truth[n["key"]] <= ci[1] + 1e-9)
    pairs = [ok for oks in inside.values() for ok in oks]
    outside = {k: v.count(False) for k, v in inside.items() if not all(v)}
    print(f"\nlockstep, {LOGS} logs of random worlds: {sum(pairs)} of {len(pairs)} (number, log) pairs "
          f"inside their intervals; outside: {outside}")
    assert len(inside) >= 15 and len(pairs) >= 15 * LOGS * 0.8
    assert sum(pairs) >= 0.9 * len(pairs), outside
    poor = {k: v.count(False) for k, v in inside.items() if v.count(False) > len(v) - int(0.8 * len(v))}
    assert poor == {}, poor


def test_the_intervals_are_no_wider_than_the_spread_from_log_to_log_warrants(calibrations):
    """An interval that holds because it is wide says nothing: each number's mean half-width
    (relative to its truth) is at most three times the spread of its relative errors from
    log to log, where that spread shows (a number the path measures exactly is bounded by
    its own resolution instead), and the estimates are not biased by more than a quarter of
    their half-width on average."""
    import math
    rel_err: dict[str, list[float]] = {}
    rel_half: dict[str, list[float]] = {}
    for seed, out in enumerate(calibrations):
        truth = {e.key: e.prior for e in Estimator(parse_scenario(random_lab(seed)), 0.0).fit([]).items}
        for n in out["numbers"]:
            t, ci = truth.get(n["key"]), n["ci95"]
            if ci is None or n["measured"] is None or not t:
                continue
            rel_err.setdefault(n["key"], []).append((n["measured"] - t) / abs(t))
            rel_half.setdefault(n["key"], []).append((ci[1] - ci[0]) / 2 / abs(t))
    checked = 0
    for key, errors in rel_err.items():
        if len(errors) < 10:
            continue
        spread = math.sqrt(sum(e * e for e in errors) / len(errors))
        half = sum(rel_half[key]) / len(rel_half[key])
        assert half <= 3 * max(spread, 0.01), (key, half, spread)
        assert abs(sum(errors) / len(errors)) <= max(0.25 * half, 0.002), (key, errors)
        checked += 1
    assert checked >= 12


SERVICE_LOGS, SERVICE_SCALE, SERVICE_HOURS = 10, 300, "2.5"


def service_calibration(args: tuple[int, str]) -> dict:
    """maggied time-scaled (a faithful scale) in random world ``seed`` — the boards' world,
    the robot told the lab (``[maggied] world``: a file of the lab's structure) — and
    calibrate's JSON of its state directory."""

    from service_helpers import run_to_end
    seed, where = args
    d = Path(where) / f"service{seed}"
    d.mkdir()
    (d / "world.toml").write_text(random_lab(seed))
    config = d / "maggied.toml"
    config.write_text(f'[maggied]\nhardware = "sim"\npolicy = "oql"\nworld = "world.toml"\n'
                      f'time_scale = {SERVICE_SCALE}\nstate_dir = "state"\nsocket = "ctl.sock"\n'
                      f'seed = {seed}\n')
    done = run_to_end(config, "--hours", SERVICE_HOURS, timeout=1200)
    assert done.returncode == 0, done.stderr
    return calibrated(d / "state")


@pytest.mark.slow
@pytest.mark.timeout(3600)
def test_each_true_number_is_inside_its_interval_on_the_services_own_path(tmp_path):
    """``pytest -m slow``: the same on 10 logs of maggied itself, time-scaled at 300 (the
    robot's own lag in its readings' times and its skills' ends). The lengths of skills are
    left out: on a time-scaled robot they are what it lives, its own lag included (the
    lockstep logs above hold them to the world's)."""
    with ProcessPoolExecutor(2) as pool:
        outs = list(pool.map(service_calibration, [(seed, str(tmp_path)) for seed in range(SERVICE_LOGS)]))
    inside: dict[str, list[bool]] = {}
    for seed, out in enumerate(outs):
        truth = {e.key: e.prior for e in Estimator(parse_scenario(random_lab(seed)), 0.0).fit([]).items}
        for n in out["numbers"]:
            if n["ci95"] is None or n["measured"] is None or n["key"] not in truth \
                    or n["key"].endswith(".duration_s"):
                continue
            low, high = n["ci95"]
            inside.setdefault(n["key"], []).append(low - 1e-9 <= truth[n["key"]] <= high + 1e-9)
    pairs = [ok for oks in inside.values() for ok in oks]
    print(f"\nmaggied at time scale {SERVICE_SCALE}, {SERVICE_LOGS} logs of random worlds: "
          f"{sum(pairs)} of {len(pairs)} (number, log) pairs inside their intervals; outside: "
          f"{ {k: v.count(False) for k, v in inside.items() if not all(v)} }")
    assert len(pairs) >= 10 * SERVICE_LOGS and sum(pairs) >= 0.9 * len(pairs)
