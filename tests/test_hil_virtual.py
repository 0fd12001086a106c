"""Hardware in the loop over python-can's virtual bus: the real drivers, machines and skills
against the emulated boards (which wrap the fast simulator's own World)."""

import json
import threading
import time

import numpy as np

from conftest import hil
from maggie_hw.cli import main
from maggie_hw.protocol import load_database
from maggie_hw.sim.experiment import run_protocol

FUN = 2


def greedy(agent, inner, states):
    feasible = agent.layout.feasible(states)
    values = agent.policy.values(inner, states, feasible)
    return agent.scenario.actions[feasible[int(np.argmax(values))]].name


def act(env, lab, name):
    obs, reward, _, _, info = env.step(lab.action_index(name))
    return obs, info


def test_time_scaled_learning_session_learns_the_papers_chain(lab):
    """3 robot-hours of exploring through the whole stack; then, with fun dominant, far from
    the player and no music: go to player -> play -> dance."""
    with hil(lab, scale=1500, seed=0) as (env, hw):
        result = run_protocol(lab, "oql", 0, env=env, hours={"explore": 3.0, "exploit": 0.0})
        drops = env.drivers.drops.snapshot()
    agent = result.agent
    assert result.phases["explore"].decisions > 100 and agent.updates > 100
    assert greedy(agent, FUN, (0, 1, 1)) == "go_to_player"
    assert greedy(agent, FUN, (1, 1, 0)) == "play"
    assert greedy(agent, FUN, (2, 0, 0)) == "dance"
    assert drops == {}


def test_every_frame_on_the_wire_decodes_with_the_dbc(lab):
    frames = []
    with hil(lab, scale=1000, seed=2, sniff=frames) as (env, hw):
        run_protocol(lab, "random", 2, env=env, hours={"explore": 0.5, "exploit": 0.0})
    db = load_database()
    names = set()
    for msg in frames:
        m = db.get_message_by_frame_id(msg.arbitration_id)
        m.decode(bytes(msg.data), decode_choices=True)          # raises on any mismatch
        assert len(msg.data) == m.length
        names.add(m.name)
    assert {"PC_Heartbeat", "BASE_Heartbeat", "BATTERY_Heartbeat", "IR_Heartbeat", "BASE_Command",
            "BASE_Status", "BATTERY_Status", "IR_Send", "IR_Ack", "IR_Sound"} <= names
    assert len(frames) > 500


def test_silenced_board_fails_the_skill_within_three_heartbeats(lab):
    with hil(lab, scale=100, seed=1) as (env, hw):
        act(env, lab, "go_to_player")
        act(env, lab, "play")
        before = env.observation()
        assert env.machines.state_names()["music"] == "listening"
        silenced_at = []

        def silence():
            silenced_at.append(time.monotonic())
            hw.silence("BASE")

        threading.Timer(0.1, silence).start()                   # 10 robot-s into the dance
        obs, info = act(env, lab, "dance")
        failed_at = time.monotonic()
        last_heartbeat = env.drivers.base.last_heartbeat
    assert info["status"] == "failed" and info["reason"] == "board BASE lost"
    assert info["effects_applied"] == 0
    boredom = 0
    assert obs.drives[boredom] > before.drives[boredom]         # not satisfied: it kept growing
    lost = [e for e in env.health.items()]
    assert ("BASE", "lost") in lost
    # heartbeat period 0.1 s: lost 3 periods after the last heartbeat, seen at the next poll
    assert last_heartbeat <= silenced_at[0]
    assert 0.3 <= failed_at - last_heartbeat < 0.3 + 0.2


def test_refused_ir_command_fails_play_and_leaves_the_music(lab):
    with hil(lab, scale=100, seed=1) as (env, hw):
        act(env, lab, "go_to_player")
        hw.faults.refuse.add("IR")
        obs, info = act(env, lab, "play")
        music = hw.world.states[lab.object_index("music")]
    assert info["status"] == "failed" and info["reason"] == "IR emitter refused the code"
    assert env.machines.state_names()["music"] == "not_listening"
    assert music == lab.state_index("music", "not_listening")


def test_garbage_frames_are_counted_never_raised(lab):
    with hil(lab, scale=100, seed=1) as (env, hw):
        hw.send_garbage(10_000)
        deadline = time.monotonic() + 20
        while env.drivers.drops.total < 10_000 and time.monotonic() < deadline:
            env.pump(1.0)
        drops = env.drivers.drops.snapshot()
        obs, info = act(env, lab, "remain")                    # the loop goes on
        faults = list(env.faults)
    assert drops == {"unknown_id": 2500, "wrong_length": 2500, "out_of_range": 5000}
    assert info["status"] == "succeeded" and faults == []


def test_base_watchdog_stops_the_base_when_the_pc_heartbeat_stops(lab):
    with hil(lab, scale=10, seed=1) as (env, hw):
        base = env.drivers.base
        base.go_to("player")
        deadline = time.monotonic() + 2
        while hw.nav != "moving" and time.monotonic() < deadline:
            time.sleep(0.01)
        assert hw.nav == "moving"
        env.drivers.pc.stop_beating()
        stopped = time.monotonic()
        while hw.nav == "moving" and time.monotonic() < stopped + 2:
            time.sleep(0.01)
        halted_after = time.monotonic() - stopped
        nav, trips, activity = hw.nav, hw.watchdog_trips, hw.world.activity
        base.go_to("player")                                   # no heartbeat: it will not move
        time.sleep(0.1)
        refused = hw.base_ack
    assert nav == "halted" and trips == 1 and activity is None
    # 0.5 s after the last heartbeat, which came at most one period (0.1 s) before it stopped
    assert 0.5 - 0.1 <= halted_after < 0.5 + 0.3
    assert refused == "refused"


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
    import can
    frames = list(can.LogReader(str(log)))
    ids = {f.arbitration_id for f in frames}
    assert 0x701 in ids and 0x202 in ids and 0x182 in ids      # sent and received both


def test_maggie_run_rejects_a_bad_bus(capsys):
    assert main(["run", "-i", "nosuchinterface", "-c", "x", "--quiet"]) == 2
    assert "cannot open the CAN bus" in capsys.readouterr().err


def test_failed_navigation_fails_go_to_player(lab):
    with hil(lab, scale=100, seed=1) as (env, hw):
        hw.faults.fail_next_navigation = True
        obs, info = act(env, lab, "go_to_player")
        world_player = hw.world.states[lab.object_index("player")]
        again, info2 = act(env, lab, "go_to_player")         # the fault was for one navigation
    assert info["status"] == "failed" and info["reason"] == "navigation failed"
    assert world_player == lab.state_index("player", "far")
    assert env.machines.state_names()["player"] == "near_off" and info2["status"] == "succeeded"


def test_stalled_charging_fails_charge_by_its_deadline(lab):
    with hil(lab, scale=200, seed=1) as (env, hw):
        act(env, lab, "go_to_player")
        hw.stall_charging()
        obs, info = act(env, lab, "charge")                    # at the dock, but no current
        plugged = env.machines.state_names()["dock"]
        stalled_level = env.perception.battery
        hw.stall_charging(False)
        obs, info2 = act(env, lab, "remain")
        charging_again = env.perception.battery
        obs, info3 = act(env, lab, "go_to_player")             # the base takes new commands
    assert info["status"] == "failed" and info["reason"] == "deadline passed"
    assert info["effects_applied"] == 0 and plugged == "plugged"
    assert stalled_level < 100.0 and charging_again > stalled_level
    assert info2["status"] == "succeeded" and info3["status"] == "succeeded"


def test_refused_base_command_fails_the_skill_with_that_reason(lab):
    with hil(lab, scale=100, seed=1) as (env, hw):
        hw.faults.refuse.add("BASE")
        obs, info = act(env, lab, "go_to_player")
        hw.faults.refuse.discard("BASE")
        again, info2 = act(env, lab, "go_to_player")
    assert info["status"] == "failed" and info["reason"] == "base refused the command"
    assert info2["status"] == "succeeded"


def test_depletion_over_can_fails_the_skill_and_holds_the_robot_inactive(lab):
    with hil(lab, scale=500, seed=1) as (env, hw):
        act(env, lab, "go_to_player")                            # unplugged, near the player
        with hw.lock:
            hw.world.levels[0] = 0.2                              # 8 s of standing still
        env.pump(2.0)
        obs, info = act(env, lab, "idle")
        metrics = env.take_metrics()
        states = env.machines.state_names()
    assert info["status"] == "failed" and info["reason"] == "battery depleted"
    assert info["depleted"] and metrics.depletions == 1
    # carried to the dock and inactive for the scenario's 10 minutes
    assert states["dock"] == "plugged" and states["player"] == "far"
    assert 600.0 <= info["duration_s"] < 600.0 + 30.0
