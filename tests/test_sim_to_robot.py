"""From the simulator to the robot: a decision log calibrates the scenario it was lived in."""

import json
import sqlite3

import numpy as np
import pytest

from maggie_hw.cli import main
from maggie_hw.runs.many import simulate
from maggie_hw.runs.registry import policy_factory
from maggie_hw.scenario import load_scenario
from maggie_hw.service.state.decision_log import DecisionLog
from maggie_hw.vocabulary import policy_seed

from service_helpers import Daemon, check_replay, journal_entries, run_to_end, write_config

# what lab_field changes from the lab, in the units of the scenario file
PERTURBED = {
    "levels.battery.rate_per_minute": -2.25,
    "objects.player.actions.go_to_player.level_rates.battery": -4.5,
    "objects.music.actions.dance.level_rates.battery": -4.5,
    "objects.music.actions.dance.duration_s": 90.0,
    "drives.calm.growth_per_minute": 3.0,
    "events[0].mean_s": 480.0,
}


@pytest.fixture(scope="module")
def field_log(tmp_path_factory):
    """Six robot-hours of OQL exploring lab_field, as a decision log."""
    path = tmp_path_factory.mktemp("field") / "decisions.sqlite"
    assert main(["simulate", "--scenario", "lab_field", "--policy", "oql", "--seeds", "1",
                 "--explore-hours", "6", "--exploit-hours", "0", "--decision-log", str(path),
                 "--quiet"]) == 0
    return path


def test_calibrate_recovers_every_perturbed_number_within_its_interval(field_log, tmp_path, capsys):
    capsys.readouterr()
    out = tmp_path / "calibrated.toml"
    assert main(["calibrate", str(field_log), "--scenario", "lab", "-o", str(out), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    numbers = {n["key"]: n for n in report["numbers"]}
    assert report["steps"] > 200 and report["prior"] == "lab"
    for key, true in PERTURBED.items():
        n = numbers[key]
        lo, hi = n["ci95"]
        slack = 1e-9 * abs(true)
        assert lo - slack <= true <= hi + slack, (key, n)
        assert n["used"] and n["count"] >= 5, (key, n)
    # the calibrated file keeps the lab's structure and carries the measured numbers
    cal, lab, field = load_scenario(out), load_scenario("lab"), load_scenario("lab_field")
    assert [a.name for a in cal.actions] == [a.name for a in lab.actions]
    dance = cal.actions[cal.action_index("dance")]
    assert dance.duration_s == pytest.approx(90.0, rel=1e-5)
    assert cal.levels[0].default_rate_per_s == pytest.approx(field.levels[0].default_rate_per_s, rel=1e-5)
    assert cal.drives[1].growth_per_s == pytest.approx(field.drives[1].growth_per_s, rel=1e-5)
    assert 280 < cal.events[0].mean_s < 850
    # what decision points cannot show apart is kept, and says why
    charge = numbers["objects.dock.actions.charge.duration_s"]
    assert not charge["used"] and "not seen apart" in charge["why"]
    assert cal.actions[cal.action_index("charge")].duration_s == 30.0


def test_calibrate_prints_prior_against_measured(field_log, capsys):
    capsys.readouterr()
    assert main(["calibrate", str(field_log), "--scenario", "lab"]) == 0
    out = capsys.readouterr().out
    assert "| objects.music.actions.dance.duration_s" in out and "-o FILE writes" in out
    # the reasons are said once each below the table, which fits a terminal's 160 columns
    # (each row's reason in it made it ~260)
    table = [line for line in out.splitlines() if line.startswith("|")]
    assert table and max(map(len, table)) <= 160 and "(1) " in out


def test_calibrate_refuses_a_log_of_another_world_and_a_missing_one(field_log, tmp_path, capsys):
    assert main(["calibrate", str(field_log), "--scenario", "tests/scenarios/glass.toml"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "does not fit scenario 'glass'" in err[0]
    assert main(["calibrate", str(tmp_path / "none.sqlite")]) == 2
    assert "no such decision log" in capsys.readouterr().err
    # the log names lab_field, which is bundled: it is the default prior
    assert main(["calibrate", str(field_log), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["prior"] == "lab_field"


def test_a_schema_1_log_is_read_as_it_is_and_its_old_rows_are_skipped(field_log, tmp_path, capsys):
    """A reader reads an older log with the columns it lacks at their defaults, and never
    writes it (it may be the service's, in use); the service upgrades its own in place."""
    old = tmp_path / "old.sqlite"
    db = sqlite3.connect(old)
    db.executescript(
        "CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);"
        "INSERT INTO meta VALUES ('schema', '1'), ('scenario', 'lab'), ('policy', 'oql');"
        "CREATE TABLE steps (id INTEGER PRIMARY KEY, time_s REAL NOT NULL, duration_s REAL NOT NULL,"
        " phase TEXT NOT NULL, drives TEXT NOT NULL, drives_after TEXT NOT NULL,"
        " motivations TEXT NOT NULL, dominant TEXT NOT NULL, states TEXT NOT NULL,"
        " states_after TEXT NOT NULL, action TEXT NOT NULL, status TEXT NOT NULL, reason TEXT NOT NULL,"
        " reward REAL NOT NULL, wellbeing REAL NOT NULL, wellbeing_after REAL NOT NULL,"
        " wb_integral REAL NOT NULL, secure_s REAL NOT NULL, depleted INTEGER NOT NULL,"
        " update_index INTEGER, q_object TEXT, q_inner TEXT, q_state TEXT, q_after REAL);")
    db.execute("INSERT INTO steps VALUES (1, 0, 10, 'explore', '{}', '{}', '{}', 'none', '{}', '{}',"
               " 'remain', 'succeeded', '', 0, 20, 20, 200, 10, 0, NULL, NULL, NULL, NULL, NULL)")
    db.commit()
    db.close()
    before = old.read_bytes()
    log = DecisionLog(old, create=False)
    rows = list(log.rows())
    log.close()
    assert rows[0]["levels"] == {} and rows[0]["readings"] == [] and rows[0]["action"] == "remain"
    assert old.read_bytes() == before                       # read, not written
    assert main(["calibrate", str(old)]) == 2
    assert "no step with level readings" in capsys.readouterr().err
    DecisionLog(old, "lab", policy="oql").close()            # the service's own: upgraded in place
    db = sqlite3.connect(old)
    assert db.execute("SELECT value FROM meta WHERE key='schema'").fetchone() == ("5",)
    columns = {r[1] for r in db.execute("PRAGMA table_info(steps)")}
    # every column each schema since 1 added: schema 2's levels as much as schema 4's moves
    assert {"levels", "levels_after", "readings", "world", "unexpected", "moves"} <= columns
    assert db.execute("SELECT COUNT(*) FROM acts").fetchone() == (0,)      # schema 5's table
    db.close()


def test_a_log_keeps_what_the_gauge_read_and_calibrate_reads_it_back(tmp_path):
    """Schema 3: each step's readings (as offsets from its start) and whether it was
    experience of the world; the records calibrate rebuilds are the ones the learner had."""
    from maggie_hw.decision.observation import experience_entry, experience_from, kept_readings
    from maggie_hw.service.readers.calibrate import read_log
    from maggie_hw.vocabulary import learned_from

    log = tmp_path / "real.sqlite"
    assert main(["simulate", "--scenario", "lab_real", "--prior", "lab", "--policy", "random", "--seeds", "1",
                 "--explore-hours", "1", "--exploit-hours", "0", "--decision-log", str(log), "--quiet"]) == 0
    world, lab = load_scenario("lab_real"), load_scenario("lab")
    steps = []
    simulate(world, "random", 0, hours={"explore": 1.0, "exploit": 0.0}, prior=lab, on_step=steps.append)
    learned = [s for s in steps if learned_from(s.info)]
    records = read_log(log, lab).records
    assert len(records) == len(learned) > 50
    for k, (r, s) in enumerate(zip(records, learned)):
        want = kept_readings(s.info["readings"])
        assert [(li, y) for li, _, y in r.readings] == [(li, y) for li, _, y in want]
        assert [t for _, t, _ in r.readings] == pytest.approx([t for _, t, _ in want], abs=1e-9)
        assert r.follows == (k > 0)                 # the random policy never has a step rejected here
        assert experience_from(json.loads(json.dumps(experience_entry(r)))) == r     # as the journal keeps it


def test_decision_log_records_one_run_only(tmp_path, capsys):
    path = tmp_path / "d.sqlite"
    assert main(["simulate", "--seeds", "2", "--decision-log", str(path), "--quiet"]) == 2
    assert "one --policy and --seeds 1" in capsys.readouterr().err
    assert main(["simulate", "--seeds", "1", "--hours", "0.1", "--decision-log", str(path), "--quiet"]) == 0
    assert main(["simulate", "--seeds", "1", "--hours", "0.1", "--decision-log", str(path), "--quiet"]) == 2
    assert "exists" in capsys.readouterr().err
    assert main(["report", str(path), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["results"][0]["policy"] == "oql"


# -- pretrained tables ------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    d = tmp_path_factory.mktemp("trained")
    assert main(["train", "--policy", "oql", "--hours", "1", "--quiet", "-o", str(d / "oql.npz")]) == 0
    assert main(["train", "--policy", "model-based", "--hours", "0", "--quiet", "-o", str(d / "mb.npz")]) == 0
    return d


def test_a_run_starts_from_the_trained_tables_in_a_world_of_other_numbers(trained):
    field = load_scenario("lab_field")
    policy = policy_factory("oql", trained / "oql.npz")(field, np.random.SeedSequence(1))
    with np.load(trained / "oql.npz", allow_pickle=False) as data:
        for o, table in zip(field.objects, policy.tables.tables):
            assert np.array_equal(table, data[f"q_{o.name}"])
    assert not np.all(policy.tables.flat == field.personality.initial_q)
    # ... and learns on from them: the first update reads the trained value
    first: list = []
    simulate(field, "oql", 0, hours={"explore": 0.05, "exploit": 0.0}, initial_tables=trained / "oql.npz",
             on_step=lambda s: first.append(s) if s.update is not None and not first else None)
    u = first[0].update
    spec = field.actions[u.action]
    assert u.q_before == policy.tables.tables[spec.obj][u.inner, u.states[spec.obj], spec.local]


def test_a_trained_plan_starts_model_based_without_planning(trained):
    lab = load_scenario("lab")
    policy = policy_factory("model-based", trained / "mb.npz")(lab, np.random.SeedSequence(1))
    assert policy.planner.plans == 0                     # nothing was planned: the file's plan
    fresh = policy_factory("model-based")(lab, policy_seed(0))      # as 'maggie train --seed 0' did
    assert fresh.planner.plans == 1
    assert policy.plan.index == fresh.plan.index                 # the same planner, the same seed
    assert np.array_equal(policy.plan.q, fresh.plan.q)
    key = next(iter(policy.plan.index))
    with np.load(trained / "mb.npz", allow_pickle=False) as data:
        row = [str(k) for k in data["plan_keys"].tolist()].index(str(key))
        assert np.array_equal(policy.plan.q[policy.plan.index[key]], data["plan_q"][row])


def test_tables_that_cannot_start_the_run_are_one_line(trained, tmp_path, capsys):
    cases = [
        (["--scenario", "tests/scenarios/glass.toml"], "are not those of 'glass'"),
        # (it said "holds 'object' tables, expected 'flat'": the file format's words)
        (["--policy", "flat"], "holds Q-tables of oql or no-collateral (one table per object); this "
                               "needs a flat Q-table of policy flat"),
        (["--policy", "random"], "'random' has no tables to start from"),
        (["--policy", "model-based"], "this needs a plan of model-based (no Q-tables): train (maggie "
                                      "train --policy) the policy that runs here"),
    ]
    for extra, message in cases:
        capsys.readouterr()
        assert main(["simulate", "--initial-tables", str(trained / "oql.npz"), "--seeds", "1",
                     "--hours", "0.1", "--quiet", *extra]) == 2, extra
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and message in err[0], (extra, err)
    docks = tmp_path / "docks.toml"
    assert main(["scenario", "generate", "--family", "docks", "--count", "2", "-o", str(docks)]) == 0
    capsys.readouterr()
    assert main(["simulate", "--scenario", str(docks), "--policy", "model-based", "--initial-tables",
                 str(trained / "mb.npz"), "--seeds", "1", "--hours", "0.1", "--quiet"]) == 2
    assert "are not those of" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exit_:
        main(["train", "--policy", "oql", "-o", str(tmp_path / "x.npz"), "--hours", "-1"])
    assert exit_.value.code == 2 and "expected a number >= 0" in capsys.readouterr().err


# -- tables into the service ------------------------------------------------------------------------
def test_maggied_starts_from_initial_tables_and_a_load_survives_a_sigkill(trained, tmp_path, capsys):
    """initial_tables seeds a fresh state; 'maggie console load' into the running, time-scaled
    service is journaled; a SIGKILL right after it loses nothing: the journal, replayed with
    its loads, is the tables, and the restart resumes from it."""
    lab = load_scenario("lab")
    other = tmp_path / "other.npz"
    assert main(["train", "--policy", "oql", "--hours", "2", "--seed", "7", "--quiet", "-o", str(other)]) == 0
    config = write_config(tmp_path, initial_tables=f'"{trained / "oql.npz"}"')
    socket = str(tmp_path / "ctl.sock")
    d = Daemon(config, "--print-updates")
    try:
        d.wait_for("maggied: ready")
        d.wait_for("durable 3")
        capsys.readouterr()
        assert main(["console", "load", str(tmp_path / "none.npz"), "--socket", socket]) == 2
        assert "none.npz: cannot read the tables: No such file" in capsys.readouterr().err
        assert main(["console", "load", str(other), "--socket", socket]) == 0
        said = capsys.readouterr().out
        assert said.startswith(f"tables from {other} loaded at update ") and "loaded-0002.npz" in said
    finally:
        d.kill()                                            # right after the load
    state = tmp_path / "state"
    loads = [e for e in journal_entries(state / "journal.jsonl") if e.get("kind") == "load"]
    assert [e["file"] for e in loads] == ["loaded-0001.npz", "loaded-0002.npz"] and loads[0]["at"] == 0
    assert (state / "loaded-0002.npz").read_bytes() == other.read_bytes()
    # the restart replays both loads (checking every replayed value against the journal), marks
    # a step whose update the kill kept from the journal, and goes on; initial_tables does not
    # apply again
    d = Daemon(config, "--print-updates")
    try:
        d.wait_for("maggied: ready")
        d.wait_for("durable")
        capsys.readouterr()
        assert main(["console", "status", "--json", "--socket", socket]) == 0
        loaded = json.loads(capsys.readouterr().out)["status"]["tables_loaded"]
        assert loaded == {"file": str(other), "kept_as": "loaded-0002.npz", "at": loads[1]["at"]}
    finally:
        assert d.terminate() == 0
    assert "initial_tables" in d.proc.stderr.read()
    entries = check_replay(lab, state)
    assert len(entries) > loads[1]["at"]


def test_initial_tables_that_cannot_start_the_service_are_a_configuration_error(trained, tmp_path):
    for name, expected in (("none.npz", "no such file"),
                           ("mb.npz", "this needs Q-tables of oql or no-collateral")):
        path = trained / name if name == "mb.npz" else tmp_path / name
        config = write_config(tmp_path, initial_tables=f'"{path}"')
        done = run_to_end(config, "--hours", "0.1")
        assert done.returncode == 2
        err = done.stderr.strip().splitlines()
        assert len(err) == 1 and "initial_tables" in err[0] and expected in err[0], err
        assert "--fresh" not in done.stderr


def test_maggie_run_starts_from_trained_tables_over_can(trained, capsys):
    capsys.readouterr()
    assert main(["run", "--initial-tables", str(trained / "oql.npz"), "--hours", "0.05",
                 "--time-scale", "2000", "--quiet", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["results"][0]["phases"]["explore"]["decisions"] > 0
    assert main(["run", "--initial-tables", str(trained / "mb.npz"), "--hours", "0.05", "--quiet"]) == 2
    assert "this needs Q-tables of oql or no-collateral" in capsys.readouterr().err


def test_calibrate_lists_the_changes_the_robots_estimator_finds(tmp_path, capsys):
    """calibrate did not say what changed in the world, though the estimator knows: over a
    log of lab_drift (another room from hour 24: a dance of 90 s, drains half as steep again),
    estimating as the robot does, it lists the changes it found — which number, when, its
    value before and after — after the drift, and a line says so in the table."""
    log = tmp_path / "drift.sqlite"
    assert main(["simulate", "--scenario", "lab_drift", "--policy", "random", "--seeds", "1",
                 "--explore-hours", "40", "--exploit-hours", "0", "--quiet", "--json",
                 "--decision-log", str(log)]) == 0
    capsys.readouterr()
    assert main(["calibrate", str(log), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    found = {c["key"]: c for c in out["changes"]}
    dance = found.get("objects.music.actions.dance.duration_s")
    assert dance is not None and dance["found_s"] >= 24 * 3600 and dance["before"] < 70 < dance["after"]
    assert all(c["found_s"] >= 24 * 3600 - 2 * 3600 for c in out["changes"]), out["changes"]
    assert out["unexpected"] == []
    assert main(["calibrate", str(log)]) == 0
    table = capsys.readouterr().out
    assert "changes of the world's numbers found" in table and "dance.duration_s" in table
