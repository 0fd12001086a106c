"""Sweeps: the rows are the runs themselves, on any backend, and nothing is lost or redone."""

import contextlib
import os
import signal
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import pytest
from optuna.trial import TrialState

from maggie_hw.cli import main
from maggie_hw.errors import MaggieError
from maggie_hw.loop.stats import mean_ci95
from maggie_hw.runs.many import simulate
from maggie_hw.scenario import load_scenario, parse_scenario, scenario_text
from maggie_hw.sweep.backends import Backend, LocalBackend
from maggie_hw.sweep.execute import run_grid
from maggie_hw.sweep.search import complete_trials, open_study, run_search
from maggie_hw.sweep.spec import load_spec
from maggie_hw.sweep.summary import settings
from maggie_hw.sweep.table import ResultsTable, read_table

from service_helpers import children_of, running, wait_until

GRID = """\
[sweep]
scenarios = ["lab"]
policies = ["oql", "flat"]
seeds = [3, 4]
hours = { explore = 1.0, exploit = 1.0 }

[grid.personality]
gamma = [0.7, 0.9]
explore.delta = [5.0, 20.0]
"""

SEARCH = """\
[sweep]
name = "tiny"
scenarios = ["lab"]
policies = ["oql"]
seeds = 2
hours = { explore = 1.0, exploit = 1.0 }

[search]
trials = {trials}
holdout_seeds = 2
[search.ranges.personality]
gamma = { low = 0.5, high = 0.95 }
explore.alpha_hold_updates = { low = 50, high = 300 }
exploit.temperature = { choices = [1.0, 2.0] }
"""


def write(tmp_path: Path, text: str, name: str = "spec.toml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def grid_rows(spec_path: Path, table_path: Path, backend: Backend) -> list[dict]:
    spec = load_spec(spec_path)
    with ResultsTable(table_path, spec.keys) as table, backend:
        run_grid(spec, table, backend)
    return read_table(table_path).rows


def without_wall(rows: list[dict]) -> list[dict]:
    return sorted(({k: v for k, v in r.items() if k != "wall_s"} for r in rows),
                  key=lambda r: (r["run_id"], r["phase"]))


def runs_in(path: Path) -> int:
    """Whole runs in a table a running sweep writes (none before its header is there)."""
    try:
        return len({r["run_id"] for r in read_table(path).rows})
    except MaggieError:
        return 0


def test_each_row_is_the_run_of_its_inputs(tmp_path):
    rows = grid_rows(write(tmp_path, GRID), tmp_path / "r.csv", Backend())
    assert len(rows) == 2 * 2 * 2 * 2 * 2                    # gamma x delta x policy x seed x phase
    seen = set()
    for r in rows:
        told = load_scenario("lab", personality={"gamma": r["personality.gamma"],
                                                 "explore": {"delta": r["personality.explore.delta"]}})
        direct = simulate(told, r["policy"], r["seed"], hours={"explore": 1.0, "exploit": 1.0})
        m = direct.phases[r["phase"]]
        assert (r["secure_fraction"], r["wellbeing_mean"], r["depletions"], r["decisions"],
                r["duration_s"]) == (m.secure_fraction, m.wellbeing_mean, m.depletions, m.decisions,
                                     m.duration_s)
        assert r["hours"] == 1.0 and r["scenario"] == "lab" and r["prior"] == ""
        seen.add((r["policy"], r["seed"], r["personality.gamma"], r["personality.explore.delta"]))
    assert len(seen) == 16


def test_two_processes_give_the_serial_rows(tmp_path):
    spec = write(tmp_path, GRID)
    serial = grid_rows(spec, tmp_path / "serial.csv", Backend())
    local = grid_rows(spec, tmp_path / "local.csv", LocalBackend(2))
    assert without_wall(serial) == without_wall(local)


def test_a_torn_tail_is_cut_off_and_only_the_missing_run_is_redone(tmp_path):
    spec_path = write(tmp_path, GRID)
    table_path = tmp_path / "r.csv"
    full = grid_rows(spec_path, table_path, Backend())
    data = table_path.read_bytes()
    table_path.write_bytes(data[:-40])                       # the last run's exploit row, torn
    spec = load_spec(spec_path)
    ran = []
    with ResultsTable(table_path, spec.keys) as table:
        assert table.repaired > 0 and len(table.done) == 15
        run_grid(spec, table, Backend(), lambda t, _: ran.append(t.run_id))
    assert len(ran) == 1 and ran[0] == full[-1]["run_id"]
    assert without_wall(read_table(table_path).rows) == without_wall(full)


def test_a_sweep_killed_mid_way_resumes_with_every_run_exactly_once(tmp_path):
    spec_path = write(tmp_path, GRID.replace("seeds = [3, 4]", "seeds = 6").replace(
        "hours = { explore = 1.0, exploit = 1.0 }\n", ""))    # 48 runs of the full protocol
    table_path = tmp_path / "r.csv"
    cmd = [sys.executable, "-m", "maggie_hw.cli", "sweep", str(spec_path), "-o", str(table_path),
           "--jobs", "2", "--quiet"]
    proc = subprocess.Popen(cmd, start_new_session=True, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 240                       # a ceiling, not a period
    done = 0
    try:
        while done < 3:
            assert proc.poll() is None, proc.stderr.read() if proc.stderr else ""
            assert time.monotonic() < deadline, "no run finished"
            time.sleep(0.01)
            done = runs_in(table_path)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    before = {r["run_id"] for r in read_table(table_path).rows}
    assert 3 <= len(before) < 48
    assert main(["sweep", str(spec_path), "-o", str(table_path), "--jobs", "2", "--quiet"]) == 0
    rows = read_table(table_path).rows                       # reading checks no run appears twice
    runs = [r["run_id"] for r in rows if r["phase"] == "explore"]
    assert len(runs) == len(set(runs)) == 48 and len(rows) == 96
    assert set(runs) == {t.run_id for t in load_spec(spec_path).tasks()} and before <= set(runs)


def test_a_sweep_killed_alone_leaves_no_worker_behind(tmp_path):
    spec_path = write(tmp_path, GRID.replace("seeds = [3, 4]", "seeds = 6").replace(
        "hours = { explore = 1.0, exploit = 1.0 }\n", ""))
    table_path = tmp_path / "r.csv"
    proc = subprocess.Popen([sys.executable, "-m", "maggie_hw.cli", "sweep", str(spec_path), "-o",
                             str(table_path), "--jobs", "2", "--quiet"], stderr=subprocess.DEVNULL)
    try:
        assert wait_until(lambda: runs_in(table_path) >= 1, timeout=240)
        workers = children_of(proc.pid)
        assert len(workers) == 2
    finally:
        proc.kill()                                          # the sweep alone, not its group
        proc.wait()
    assert wait_until(lambda: not any(running(w) for w in workers), timeout=30.0)


@pytest.mark.slow
def test_the_ray_backend_gives_the_local_rows(tmp_path):
    """Ray started in the sweep's own process (--ray local); the cluster by address, in
    ``make test``, is the README's steps below, whose rows are checked the same way."""
    pytest.importorskip("ray")
    from maggie_hw.sweep.backends import RayBackend

    spec = write(tmp_path, GRID)
    local = grid_rows(spec, tmp_path / "local.csv", LocalBackend(2))
    on_ray = grid_rows(spec, tmp_path / "ray.csv", RayBackend("local", num_cpus=2))
    assert without_wall(on_ray) == without_wall(local)


def test_a_search_resumes_its_study_and_judges_the_best_on_held_out_seeds(tmp_path, capsys):
    storage = tmp_path / "study.db"
    spec3 = load_spec(write(tmp_path, SEARCH.replace("{trials}", "3")))
    table_path = tmp_path / "r.csv"
    with ResultsTable(table_path, spec3.keys) as table, Backend() as backend:
        first = run_search(spec3, table, backend, storage)
    assert first.trials == 3
    # a search killed mid-trial leaves it running: the next one fails it and proposes it again
    spec5 = load_spec(write(tmp_path, SEARCH.replace("{trials}", "5")))
    study = open_study(spec5, storage)
    stale_gamma = study.ask().suggest_float("personality.gamma", 0.5, 0.95)
    ran = []
    with ResultsTable(table_path, spec5.keys) as table, Backend() as backend:
        assert len(table.done) == 3 * 2 + 2 + 2              # 3 trials, as written and best held out
        trials = []
        second = run_search(spec5, table, backend, storage, lambda t, _: ran.append(t.run_id),
                            lambda n, p, v, b: trials.append(p))
    assert second.trials == 5 and complete_trials(open_study(spec5, storage)) == 5
    assert trials[0]["personality.gamma"] == stale_gamma
    assert len(trials) == 2 and len(ran) in (4, 6)            # the first three were not redone
    # the held-out figures are those of the runs in the table, on seeds the search never tuned on
    rows = read_table(table_path).rows
    held = [r for r in rows if r["phase"] == "exploit" and r["seed"] in (2, 3)]
    as_written = sorted(r["secure_fraction"] for r in held if r["personality.gamma"] is None)
    assert sorted(second.default_holdout) == as_written
    assert all(r["seed"] in (0, 1, 2, 3) for r in rows)
    # Optuna's own tools see what the sweep printed: each trial's per-seed values and runs, and
    # the held-out comparison, in the study
    study = open_study(spec5, storage)
    by_run = {r["run_id"]: r["secure_fraction"] for r in rows if r["phase"] == "exploit"}
    for trial in study.get_trials(states=(TrialState.COMPLETE,)):
        values, runs = trial.user_attrs["values"], trial.user_attrs["run_ids"]
        assert values == [by_run[r] for r in runs] and trial.value == sum(values) / len(values)
    held_out = study.user_attrs["held_out"]
    assert held_out["seeds"] == [2, 3] and held_out["default"]["values"] == second.default_holdout
    assert held_out["tuned"]["values"] == second.best_holdout
    assert held_out["best_params"] == second.best_params
    assert [by_run[r] for r in held_out["tuned"]["run_ids"]] == second.best_holdout
    # the best setting, written as the CLI prints it, is a valid scenario
    capsys.readouterr()
    spec_file = tmp_path / "spec.toml"
    assert main(["sweep", str(spec_file), "-o", str(table_path), "--storage", str(storage),
                 "--quiet"]) == 0
    out = capsys.readouterr().out
    block = out[out.index("[personality"):]
    text, source = scenario_text("lab")
    best = parse_scenario(text, source, overrides=tomllib.loads(block))
    assert best.personality.gamma == second.best_params["personality.gamma"]
    assert "held-out" in out and "as written" in out


def test_the_report_summarises_each_setting_over_its_seeds(tmp_path, capsys):
    table_path = tmp_path / "r.csv"
    grid_rows(write(tmp_path, GRID), table_path, Backend())
    table = read_table(table_path)
    found = settings(table)
    assert len(found) == 8                                   # gamma x delta x policy
    for s in found:
        mine = [r["secure_fraction"] for r in table.rows if r["phase"] == "exploit"
                and r["policy"] == s.policy and r["personality.gamma"] == s.values[0]
                and r["personality.explore.delta"] == s.values[1]]
        assert s.mean_ci == mean_ci95(mine) and len(mine) == 2
    capsys.readouterr()
    plots = tmp_path / "plots"
    assert main(["sweep", "report", str(table_path), "--plots", str(plots)]) == 0
    out = capsys.readouterr().out
    s = found[0]
    mean, ci = s.mean_ci
    assert f"{100 * mean:.1f} ± {100 * ci:.1f}" in out and "| best per policy |" in out
    # a figure with no better way (a phase's decisions): its highest is marked as such
    assert main(["sweep", "report", str(table_path), "--metric", "exploit.decisions"]) == 0
    said = capsys.readouterr().out
    assert "| highest per policy |" in said and " best " not in said.split("\n", 1)[1]
    pngs = sorted(p.name for p in plots.iterdir())
    assert pngs == ["heatmap_personality_gamma_personality_explore_delta.png",
                    "personality_explore_delta.png", "personality_gamma.png"]
    assert all((plots / p).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" for p in pngs)


def _grid(old: str, new: str) -> str:
    assert old in GRID
    return GRID.replace(old, new)


def _search(old: str, new: str) -> str:
    text = SEARCH.replace("{trials}", "3")
    assert old in text
    return text.replace(old, new)


@pytest.mark.parametrize("spec, expected", [
    (_grid("gamma = [0.7, 0.9]", "gama = [0.7, 0.9]"), "spec.toml:8: grid.personality.gama: unknown key"),
    (_grid("gamma = [0.7, 0.9]", "gamma = [0.7, 1.5]"),
     "spec.toml:8: grid.personality.gamma: expected 0 <= gamma < 1"),
    (_grid("gamma = [0.7, 0.9]", "gamma = []"),
     "spec.toml:8: grid.personality.gamma: expected a non-empty list"),
    (_grid('policies = ["oql", "flat"]', 'policies = ["oqll"]'),
     'spec.toml:3: sweep.policies[0]: unknown policy: "oqll"'),
    (_grid("seeds = [3, 4]", "seeds = 0"), "spec.toml:4: sweep.seeds: expected a number of seeds >= 1"),
    (_grid('scenarios = ["lab"]', 'scenarios = ["nowhere.toml"]'), "spec.toml:2: sweep.scenarios[0]:"),
    (GRID + "\n[search]\ntrials = 3\n", "expected either a [grid] table"),
    (_search("high = 0.95", "high = 0.4"), "search.ranges.personality.gamma: expected low < high"),
    (_search("high = 300", "high = 400"),
     "with personality.gamma = 0.5, personality.explore.alpha_hold_updates = 400"),
])
def test_a_bad_spec_is_one_line_at_its_line(tmp_path, capsys, spec, expected):
    path = write(tmp_path, spec)
    assert main(["sweep", str(path), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert expected in err and err.count("\n") == 1 and "Traceback" not in err


def test_a_table_of_another_sweep_or_in_use_is_refused(tmp_path, capsys):
    table_path = tmp_path / "r.csv"
    spec_path = write(tmp_path, GRID)
    grid_rows(spec_path, table_path, Backend())
    other = write(tmp_path, GRID.replace("explore.delta = [5.0, 20.0]\n", ""), "other.toml")
    assert main(["sweep", str(other), "-o", str(table_path), "--quiet"]) == 2
    assert "written by a sweep that varied" in capsys.readouterr().err
    with ResultsTable(table_path, load_spec(spec_path).keys):
        assert main(["sweep", str(spec_path), "-o", str(table_path), "--quiet"]) == 2
        assert "another sweep is writing" in capsys.readouterr().err
    for address, said in (("127.0.0.1:1", "cannot reach a Ray cluster there"),
                          ("nonsense", "expected auto, local, HOST:PORT")):
        assert main(["sweep", str(spec_path), "-o", str(tmp_path / "ray.csv"), "--ray", address]) == 2
        assert said in capsys.readouterr().err
    assert main(["sweep", "report", str(tmp_path / "none.csv")]) == 2
    assert "no such results table" in capsys.readouterr().err
    assert main(["sweep", "report", str(spec_path)]) == 2
    assert "not a sweep's results table" in capsys.readouterr().err
    assert main(["sweep", "report", str(table_path), "--metric", "exploit.speed"]) == 2
    assert "--metric" in capsys.readouterr().err


def edit_cell(path, line, column, value):
    """The table with one cell of one line changed, as an editor would leave it."""
    lines = path.read_text().splitlines(keepends=True)
    header = lines[0].rstrip("\n").split(",")
    cells = lines[line - 1].rstrip("\n").split(",")
    cells[header.index(column)] = value
    lines[line - 1] = ",".join(cells) + "\n"
    path.write_text("".join(lines))


@pytest.mark.parametrize("column, value, said", [
    ("secure_fraction", "0.123456789", "does not match its check"),
    ("secure_fraction", "7.5", "does not match its check"),
    ("decisions", "-3.0", "does not match its check"),
])
def test_an_edited_row_is_not_used_and_its_run_is_done_again(tmp_path, capsys, column, value, said):
    """One secure_fraction changed by hand was resumed as done and moved the report's best; 7.5
    for a fraction and -3 for decisions were accepted. The row's check finds the edit."""
    spec_path = write(tmp_path, GRID)
    table_path = tmp_path / "r.csv"
    full = grid_rows(spec_path, table_path, Backend())
    edit_cell(table_path, 4, column, value)                 # the second run's explore row
    edited_run = full[2]["run_id"]
    assert main(["sweep", "report", str(table_path)]) == 0
    err = capsys.readouterr().err
    assert f"{table_path}:4: run {edited_run}'s explore row {said}" in err and "not used" in err
    assert edited_run not in {r["run_id"] for r in read_table(table_path).rows}
    spec = load_spec(spec_path)
    ran = []
    with ResultsTable(table_path, spec.keys) as table:
        assert len(table.done) == 15 and table.rejected
        run_grid(spec, table, Backend(), lambda t, _: ran.append(t.run_id))
    assert ran == [edited_run]                              # that run, and only it, again
    again = read_table(table_path)
    assert without_wall(sorted(again.rows, key=lambda r: (r["run_id"], r["phase"]))) == \
        without_wall(sorted(full, key=lambda r: (r["run_id"], r["phase"])))
    assert len(again.rejected) == 1                         # the edited rows stay, named


def test_a_row_whose_numbers_cannot_be_a_runs_is_not_used_even_with_its_check(tmp_path):
    """A fraction of 7.5 with a check made to match: the range finds it."""
    from maggie_hw.sweep.table import row_check
    spec_path = write(tmp_path, GRID)
    table_path = tmp_path / "r.csv"
    grid_rows(spec_path, table_path, Backend())
    lines = table_path.read_text().splitlines(keepends=True)
    header = lines[0].rstrip("\n").split(",")
    cells = lines[2].rstrip("\n").split(",")
    cells[header.index("secure_fraction")] = "7.5"
    cells[-1] = row_check(cells[:-1])
    lines[2] = ",".join(cells) + "\n"
    table_path.write_text("".join(lines))
    table = read_table(table_path)
    assert len(table.rejected) == 1 and "secure_fraction 7.5 is outside 0..1" in table.rejected[0]


def test_a_port_that_is_not_a_ray_cluster_is_one_line_and_leaves_no_table(tmp_path, capsys):
    """A port that accepted connections but was not Ray's passed the check, then hung for
    minutes printing Ray's C++ warnings; a failed start left a header-only results file."""
    import socket
    import threading

    pytest.importorskip("ray")
    spec = write(tmp_path, GRID)
    out = tmp_path / "r.csv"
    server = socket.socket()
    server.bind(("127.0.0.1", 0))
    server.listen()
    port = server.getsockname()[1]

    def answer_as_http_1():
        with contextlib.suppress(OSError):
            conn, _ = server.accept()
            conn.recv(100)
            conn.sendall(b"HTTP/1.1 400 Bad Request\r\n\r\n")
            conn.close()

    threading.Thread(target=answer_as_http_1, daemon=True).start()
    try:
        assert main(["sweep", str(spec), "--ray", f"127.0.0.1:{port}", "-o", str(out)]) == 2
    finally:
        server.close()
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not a Ray cluster" in err[0] and not out.exists()


def test_the_readmes_cluster_steps_work_as_written(tmp_path):
    """``ray start --head``, a sweep joining it by address, ``ray stop``: the README's steps."""
    import re
    import shutil
    ray = shutil.which("ray", path=str(Path(sys.executable).parent))
    if ray is None:
        pytest.skip("Ray is not installed")
    readme = (Path(__file__).parent.parent / "docs" / "sweeps.md").read_text()
    steps = readme.split("<!-- ray-cluster:begin -->\n```sh\n", 1)[1].split("```", 1)[0]
    commands = [line.split("#", 1)[0].strip() for line in steps.splitlines()]
    commands = [c for c in commands if c and not c.startswith("pip ")]
    spec = write(tmp_path, GRID)
    env = {**os.environ, "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}"}
    done = []
    try:
        for command in commands:
            command = command.replace("SPEC.toml", str(spec)).replace("HEAD", "127.0.0.1")
            if command.startswith("ray start --address"):
                continue                                    # a second node: this machine is one
            if command.startswith("export "):
                key, _, value = command.removeprefix("export ").partition("=")
                env[key] = value
                continue
            argv = command.split()
            done.append(subprocess.run(argv, capture_output=True, text=True, timeout=300, env=env,
                                       cwd=tmp_path))
            assert done[-1].returncode == 0, (command, done[-1].stderr[-2000:])
    finally:
        subprocess.run([ray, "stop", "--force"], capture_output=True, timeout=120, env=env)
    assert any(re.search(r"16 runs in", d.stderr) for d in done)
    # the cluster's rows are the local ones
    local = grid_rows(spec, tmp_path / "local.csv", LocalBackend(2))
    assert without_wall(read_table(spec.with_suffix(".results.csv")).rows) == without_wall(local)


def test_a_worker_forked_while_the_table_is_open_does_not_hold_its_lock(tmp_path):
    """A sweep killed with its workers locked a resumed one out ("another sweep is writing this
    results table") until the last worker had died: the forked workers held the lock too."""
    path = tmp_path / "r.csv"
    with ResultsTable(path, ["personality.gamma"]):
        wake_r, wake_w = os.pipe()
        ready_r, ready_w = os.pipe()
        pid = os.fork()
        if pid == 0:                                    # a worker: says it runs, waits until told
            os.write(ready_w, b"r")
            os.read(wake_r, 1)
            os._exit(0)
        assert os.read(ready_r, 1) == b"r"              # started, as a pool's workers are
    try:                                                # the sweep is gone; its worker is not
        with ResultsTable(path, ["personality.gamma"]) as again:
            assert again.done == {}
    finally:
        os.write(wake_w, b"x")
        os.waitpid(pid, 0)
