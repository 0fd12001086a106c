"""model-based on the robot: planning in a process of its own, each plan swapped in between two
skills, journaled, and put back at the same step by a restart."""

import hashlib
import json
import os
import signal
import time
from pathlib import Path

import numpy as np
from record_helpers import lived

from maggie_hw import __version__
from maggie_hw.cli import main
from maggie_hw.decision.agent import Agent
from maggie_hw.decision.model_based import ModelBasedPolicy, empty_plan, load_plan
from maggie_hw.decision.observation import experience_entry, experience_from
from maggie_hw.planning.background import BackgroundPlanner, OnlinePlanning
from maggie_hw.planning.estimator import Estimator
from maggie_hw.planning.planner import SimPlanner
from maggie_hw.scenario import load_scenario
from maggie_hw.service.state.decision_log import DecisionLog
from maggie_hw.service.state.learning_store import LearningStore

from service_helpers import Daemon, children_of, journal_entries, running, wait_until, write_config


def samples_of(planner_state: dict) -> dict:
    """What an estimator holds of the records a planner state stands for (not the changes
    found, which depend on when it estimated)."""
    est = Estimator(load_scenario("lab"))
    est.restore(planner_state["estimator"])
    for entry in planner_state["after"]:
        est.add(experience_from(entry))
    state = est.state()
    return {k: state[k] for k in ("records", "now", "samples", "tracks", "gaps", "since_satisfied")}


def replayed(scenario, updates: list[dict]) -> dict:
    """The state of a planner that observed every update's record, in order."""
    planner = SimPlanner(scenario, np.random.SeedSequence(0))
    for u in updates:
        planner.observe(experience_from(u["experience"]))
    return planner.state()


def test_an_experience_record_survives_the_journal_exactly():
    for e in lived("lab_field", "lab", 2.0)[:50]:
        back = experience_from(json.loads(json.dumps(experience_entry(e))))
        assert back == e


def test_the_background_planner_makes_the_plans_the_simulator_would():
    """Asked at the same records, the planning process gives the synchronous planner's plans
    bit for bit; it never makes the robot wait (plan() returns the plan in use)."""
    lab = load_scenario("lab")
    records = lived("lab_field", "lab", 2.0)
    seed = np.random.SeedSequence(11)
    sync = SimPlanner(lab, seed)
    background = BackgroundPlanner(lab, seed)
    try:
        current = sync_plan = None
        seen = 0
        for upto in (0, 5, 10, 20, 40):
            for record in records[seen:upto]:
                sync.observe(record)
                background.observe(record)
            seen = upto
            sync_plan = sync.plan(sync_plan)
            in_use = background.plan(current)
            assert in_use is (current if current is not None else in_use)
            deadline = time.monotonic() + 120                # a ceiling for a stuck process
            while background.busy:
                ready = background.poll()
                if ready is not None:
                    current = ready.plan
                    background.adopt(current)
                    assert ready.made_from == upto
                assert time.monotonic() < deadline and background.failure is None
                time.sleep(0.01)
            assert current is not None
            assert np.array_equal(current.q, sync_plan.q) and current.index == sync_plan.index
        assert {e["key"] for e in background.estimates} == {e.key for e in sync.estimates.items}
    finally:
        background.close()


def test_a_plan_swapped_into_the_running_service_survives_a_sigkill(tmp_path, capsys):
    """maggied runs model-based on the emulated lab_field, told the lab, time-scaled; it swaps
    plans in as the planning process makes them. Killed right after a swap, its journal holds
    the plan's file and line; reopened, the store puts back that plan and every skill lived,
    and the restarted service goes on from there."""
    config = write_config(tmp_path, policy='"model-based"', world='"lab_field"', time_scale="1000")
    state = tmp_path / "state"
    d = Daemon(config)
    try:
        d.wait_for("maggied: plan 1 swapped in at update 0")
        d.wait_for("maggied: ready")
        swapped = d.wait_for("maggied: plan 2 swapped in")
        capsys.readouterr()
    finally:
        d.kill()                                            # right after the swap
    version = int(swapped.split()[2])
    lines = journal_entries(state / "journal.jsonl")
    plans = [e for e in lines if e.get("kind") == "plan"]
    assert [p["version"] for p in plans][:2] == [1, 2] and plans[0]["at"] == 0
    last = plans[-1]
    assert last["version"] >= version
    kept = state / last["file"]
    assert hashlib.sha256(kept.read_bytes()).hexdigest() == last["sha256"]
    assert {e["key"] for e in last["estimates"]} >= {"levels.battery.rate_per_minute", "events[0].mean_s"}
    # the journal reopened: the last plan swapped in, and one experience record per update
    lab = load_scenario("lab")
    planner = BackgroundPlanner(lab, np.random.SeedSequence(0))
    policy = ModelBasedPolicy(lab, planner, np.random.default_rng(0),
                              plan=empty_plan(len(planner.planned_actions)))
    store = LearningStore(state, Agent(lab, policy, np.random.default_rng(0)))
    try:
        progress = store.open()
    finally:
        store.close()
    plan, _ = load_plan(lab, planner.planned_actions, kept)
    assert np.array_equal(policy.plan.q, plan.q) and policy.plan.index == plan.index
    updates = [e for e in lines if e.get("kind") not in ("plan", "load")]
    assert policy.records == progress.updates == len(updates)
    if store.replayed:           # (a kill right after a snapshot leaves no line to replay)
        assert experience_entry(policy.last) == updates[-1]["experience"]
    assert samples_of(planner.state()) == samples_of(replayed(lab, updates))
    assert store.last_plan == last
    # the restart resumes there, says so, and plans on from every skill lived
    d = Daemon(config, "--hours", "2")
    try:
        d.wait_for(f"maggied {__version__}: scenario lab, policy model-based, "
                   f"resumed at update {len(updates)} ")
        d.wait_for("maggied: ready")
        assert not any(line.startswith("maggied: model-based: making the first plan") for line in d.seen)
        assert main(["console", "status", "--json", "--socket", str(tmp_path / "ctl.sock")]) == 0
        model = json.loads(capsys.readouterr().out)["status"]["model"]
        assert model["plan"]["version"] >= last["version"] and model["estimates"]
    finally:
        assert d.terminate() == 0
    log = DecisionLog(state / "decisions.sqlite", create=False)
    try:
        indices = [r["update_index"] for r in log.rows() if r["update_index"] is not None]
    finally:
        log.close()
    assert sorted(indices) == list(range(len(indices))) and len(indices) >= len(updates)


def test_maggie_run_in_lockstep_is_the_same_run_every_time(capsys):
    """Over the CAN stack, the emulated lab in lab_field and the robot told the lab, stepped on
    one discrete-event clock: model-based plans synchronously, the world waits for nobody, and
    the run repeats exactly."""
    argv = ["run", "--scenario", "lab_field", "--prior", "lab", "--policy", "model-based",
            "--lockstep", "--hours", "0.5", "--seed", "4", "--quiet", "--json"]
    runs = []
    for _ in range(2):
        capsys.readouterr()
        assert main(argv) == 0
        runs.append(json.loads(capsys.readouterr().out))
    first = runs[0]
    assert first["prior"] == "lab" and first["lockstep"] and first["dropped_frames"] == {}
    assert first["results"][0]["phases"]["explore"]["decisions"] > 5
    assert runs[0]["results"] == runs[1]["results"]


def test_maggie_run_plans_in_the_background_on_a_scaled_clock(capsys):
    """Time-scaled, model-based's plans come from its own process and go in after a step; the
    run ends with figures (outcomes only: how many plans arrive depends on the machine)."""
    capsys.readouterr()
    assert main(["run", "--scenario", "lab_field", "--prior", "lab", "--policy", "model-based",
                 "--hours", "0.3", "--time-scale", "500", "--quiet", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["results"][0]["phases"]["explore"]["decisions"] > 0
    assert isinstance(out["plans_swapped_in"], int)     # how many: the next test, on no clock


def test_maggie_runs_online_planning_swaps_each_plan_made_into_its_policy():
    """What ``maggie run`` calls after every step: a plan the planning process has made goes
    into the policy that asked (the plan the simulator's planner makes from the same records),
    once; none is waited for."""
    lab = load_scenario("lab")
    records = lived("lab_field", "lab", 2.0)[:40]
    seed = np.random.SeedSequence(5)
    online = OnlinePlanning()
    try:
        policy = online.factory(lab, seed)
        (_, planner), = online.made
        first = policy.plan
        online.swap()
        assert online.swaps == 0 and policy.plan is first       # nothing asked, nothing swapped
        for record in records:
            planner.observe(record)
        planner.plan(policy.plan)                               # as policy.observe asks
        deadline = time.monotonic() + 120                       # a ceiling for a stuck process
        while planner.busy:
            online.swap()
            assert time.monotonic() < deadline and planner.failure is None
            time.sleep(0.01)
        online.swap()
        assert online.swaps == 1 and policy.plan is not first
        sync = SimPlanner(lab, np.random.SeedSequence(5).spawn(2)[0])   # factory's plan seed
        first_sync = sync.plan(None)
        for record in records:
            sync.observe(record)
        expected = sync.plan(first_sync)
        assert np.array_equal(policy.plan.q, expected.q) and policy.plan.index == expected.index
        online.swap()
        assert online.swaps == 1                                # each plan once
    finally:
        online.close()


def test_prior_and_lockstep_go_with_the_virtual_lab(capsys):
    for extra, said in ((["--prior", "lab"], "--prior goes with the virtual lab"),
                        (["--lockstep"], "--lockstep goes with the virtual lab")):
        capsys.readouterr()
        assert main(["run", "-i", "virtual", "-c", "nowhere", "--hours", "0.1", *extra]) == 2
        assert said in capsys.readouterr().err
    assert main(["run", "--scenario", "lab", "--prior", "tests/scenarios/glass.toml", "--hours", "0.1"]) == 2
    assert "does not have the structure" in capsys.readouterr().err


def test_the_planning_process_ends_with_the_robots(tmp_path):
    """A service killed outright leaves no planning process behind, and nothing for
    multiprocessing's resource tracker to report: "There appear to be 5 leaked semaphore
    objects" came after 31 of 47 SIGKILLs (the planning pool's queues). Its stderr is read to
    its end: until every process that holds it — the tracker too — has ended."""
    config = write_config(tmp_path, policy='"model-based"', time_scale="1000")
    d = Daemon(config)
    try:
        d.wait_for("maggied: ready")
        d.wait_for("maggied: plan ")                        # the planning process has worked
        children = children_of(d.proc.pid)
        assert planning_processes(d.proc.pid)
    finally:
        d.kill()
    assert wait_until(lambda: not any(running(c) for c in children), timeout=30.0)
    err = d.proc.stderr.read()
    assert "leaked" not in err and "resource_tracker" not in err, err


def planning_processes(pid: int) -> list[int]:
    """The planning processes among ``pid``'s children (spawn's workers, not its resource
    tracker)."""
    out = []
    for child in children_of(pid):
        try:
            cmdline = Path(f"/proc/{child}/cmdline").read_bytes()
        except FileNotFoundError:
            continue
        if b"spawn_main" in cmdline:
            out.append(child)
    return out


def test_a_planning_process_killed_while_idle_is_replaced():
    """Killed between two requests, the pool is broken when the next request comes: that
    request used to raise BrokenProcessPool out of the service's loop. It goes to a new
    process, which starts from the robot's estimator as it is then, and the plans are those
    the simulator would make."""
    lab = load_scenario("lab")
    records = lived("lab_field", "lab", 2.0)
    seed = np.random.SeedSequence(11)
    background = BackgroundPlanner(lab, seed)
    try:
        for record in records[:10]:
            background.observe(record)
        first = background.first_plan()
        assert first is not None
        for child in planning_processes(os.getpid()):
            os.kill(child, signal.SIGKILL)
        assert wait_until(lambda: not any(running(c) for c in planning_processes(os.getpid())))
        # asked with no plan in use, so that a plan is made whatever the estimates did
        # (the pool, broken, refuses the request; or takes it and fails it: either way a
        # new process gets it)
        for record in records[10:20]:
            background.observe(record)
        assert background.plan(None).index == {}                # no BrokenProcessPool here
        deadline = time.monotonic() + 120                    # a ceiling for a stuck process
        ready = None
        while ready is None:
            ready = background.poll()
            assert time.monotonic() < deadline, background.failure
            time.sleep(0.01)
        assert background.failure is None and ready.made_from == 20
        # the new process knew every record: its plan is the one of a planner fed them all
        sync = SimPlanner(lab, seed)
        for record in records[:20]:
            sync.observe(record)
        assert np.array_equal(ready.plan.q, sync.plan(None).q)
    finally:
        background.close()
