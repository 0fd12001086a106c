"""The robot stack — drivers, object machines, skills, the robot adapter — against the emulated
boards, on a manual clock: one discrete-event schedule, so every assertion is exact and none
depends on how fast or how busy the machine is.

Heartbeats are 100 ms of bus time; on a clock of scale 1 that is 0.1 robot-s. A board is lost
3 periods after its last heartbeat: the robot notices at the first look after that deadline —
an event, or at the latest 1 µs of bus time after it, when it looks again by itself.
"""

import pytest

from maggie_hw.codec import load_database
from maggie_hw.loop.experiment import run_protocol
from maggie_hw.loop.step import take_step
from maggie_hw.robot.env import INACTIVE, SUPERVISION_SLACK_S
from maggie_hw.runs.many import simulate
from maggie_hw.runs.registry import policy_factory
from maggie_hw.scenario import load_scenario, parse_scenario
from maggie_hw.sim.activity import FAILED_BY_ITSELF
from maggie_hw.vocabulary import INFRASTRUCTURE

from conftest import lab_variant, manual_lab

BOREDOM, CALM, ENERGY = 0, 1, 2
INACTIVE_S = 600.0
LOOK = SUPERVISION_SLACK_S


def act(env, name):
    obs, reward, _, _, info = env.step(env.scenario.action_index(name))
    return obs, info


def low_battery(hw, level):
    with hw.lock:
        hw.world.levels[0] = level
    hw.wake()


# -- the CAN stack and the simulator are the same robot --------------------------------------
def compare_runs(scenario, policy, seed, hours, scale=100.0):
    sim_steps, can_steps = [], []
    sim = simulate(scenario, policy, seed, hours=hours, on_step=sim_steps.append)
    with manual_lab(scenario, seed, scale=scale) as (env, hw):
        over_can = run_protocol(scenario, policy_factory(policy), seed, env, hours=hours,
                                on_step=can_steps.append)
    return sim, sim_steps, over_can, can_steps


# The battery board reports its level floored to 0.01 %: the robot's energy drive is up to
# 0.4 x 0.01 higher than the world's, its wellbeing up to 0.3 x 0.004 = 0.0012 lower.
WB_RESOLUTION = 0.3 * 0.4 * 0.01


@pytest.mark.parametrize("variant, policy, seed, hours", [
    ("lab", "oql", 0, {"explore": 0.5, "exploit": 0.5}),
    ("lab", "oql", 1, {"explore": 0.5, "exploit": 0.5}),
    ("low battery", "oql", 1, {"explore": 0.5, "exploit": 0.0}),     # a depletion, its rescue
])
def test_can_stack_and_simulator_make_the_same_decisions(lab, variant, policy, seed, hours):
    scenario = lab if variant == "lab" else lab_variant(
        ("rate_per_minute = -1.5", "rate_per_minute = -6.0"), ("initial = 100.0", "initial = 5.0"))
    sim, sim_steps, over_can, can_steps = compare_runs(scenario, policy, seed, hours)
    assert len(can_steps) == len(sim_steps) >= 10
    for s, c in zip(sim_steps, can_steps):
        assert (c.decision.action, c.status) == (s.decision.action, s.status)
        assert (c.reason == "battery depleted") == (s.reason == "battery depleted")
        assert c.after.states == s.after.states
        assert c.before.time_s == pytest.approx(s.before.time_s, abs=1e-6)
        assert c.after.time_s == pytest.approx(s.after.time_s, abs=1e-6)
        for d in (BOREDOM, CALM):                                # grown by the clock: exact
            assert c.after.drives[d] == pytest.approx(s.after.drives[d], abs=1e-9)
        assert 0.0 <= c.after.drives[ENERGY] - s.after.drives[ENERGY] <= 0.4 * 0.01 + 1e-9
    for phase in (p for p, h in hours.items() if h > 0):
        a, b = sim.phases[phase], over_can.phases[phase]
        assert (b.decisions, b.depletions) == (a.decisions, a.depletions)
        assert b.duration_s == pytest.approx(a.duration_s, abs=1e-6)
        assert -WB_RESOLUTION - 1e-9 <= b.wellbeing_mean - a.wellbeing_mean <= 1e-9
        assert b.secure_fraction == pytest.approx(a.secure_fraction, abs=0.005)
    if variant == "low battery":
        assert sim.phases["explore"].depletions == 1
        assert any(s.reason == "battery depleted" for s in can_steps)


WORN_CONTACT = ("[[events]]\n# The CD ends", "[[events]]\nname = \"contact_drops\"\n"
                "while = { dock = \"plugged\" }\nmean_s = 120\nset = { dock = \"unplugged\" }\n\n"
                "[[events]]\n# The CD ends")


@pytest.mark.parametrize("seed", [0, 2])
def test_a_charge_whose_contact_drops_fails_at_its_deadline_in_both_worlds(seed):
    """A worn contact that unplugs the dock while plugged: in the simulator a charge whose
    contact dropped waited for its level for ever (every policy ~2 % secure over 6 h); the
    robot's skill fails it at its deadline. The world ends it as the skill does, and the two
    paths make the same decisions."""
    scenario = lab_variant(WORN_CONTACT)
    sim, sim_steps, _, can_steps = compare_runs(scenario, "oql", seed, {"explore": 0.5, "exploit": 0.0})
    assert [(c.decision.action, c.status, c.reason) for c in can_steps] == \
        [(s.decision.action, s.status, s.reason) for s in sim_steps]
    for s, c in zip(sim_steps, can_steps):
        assert c.after.time_s == pytest.approx(s.after.time_s, abs=1e-6)
    gave_up = [s for s in sim_steps if s.reason == "deadline passed"]
    assert gave_up, "a contact should have dropped during a charge"
    assert all(scenario.actions[s.decision.action].until is not None for s in gave_up)
    assert sum(s.status == "succeeded" for s in sim_steps) > len(sim_steps) / 2   # it lives on


# -- the same robot in a world that is not exact ----------------------------------------------
def real_lab_variant(*replacements):
    from importlib import resources
    text = (resources.files("maggie_hw") / "scenarios" / "lab_real.toml").read_text()
    for old, new in replacements:
        assert old in text, old
        text = text.replace(old, new)
    return parse_scenario(text, "<lab_real variant>")


@pytest.mark.parametrize("variant, policy, seed", [
    ("lab_real", "oql", 21),          # a play, a charge, a stop and a play more fail by themselves
    ("lab_real", "oql", 23),          # a navigation, two stops, a play
    ("low battery", "oql", 1),        # a depletion through a noisy gauge: seen by the cut-off
    ("lab_real", "model-based", 0),   # estimates from the very same readings, the same plans
])
def test_in_the_real_lab_the_can_stack_and_the_simulator_are_the_same_robot(variant, policy, seed):
    """The world renders its imperfections once for both paths: the same runs vary and fail,
    the gauge reads the same samples at the same instants, and the robot over CAN makes the
    same decisions, reads the same readings during every skill, and lives the same times."""
    world = load_scenario("lab_real") if variant == "lab_real" else real_lab_variant(
        ("rate_per_minute = -1.5", "rate_per_minute = -6.0"), ("initial = 100.0", "initial = 5.0"))
    hours = {"explore": 0.5, "exploit": 0.5 if variant == "lab_real" else 0.0}
    sim_steps, can_steps = [], []
    simulate(world, policy, seed, hours=hours, on_step=sim_steps.append)
    with manual_lab(world, seed, scale=100.0) as (env, hw):
        run_protocol(world, policy_factory(policy), seed, env, hours=hours, on_step=can_steps.append)
    assert len(can_steps) == len(sim_steps) >= 10
    for s, c in zip(sim_steps, can_steps):
        assert (c.decision.action, c.status) == (s.decision.action, s.status)
        assert c.after.states == s.after.states
        assert c.after.time_s == pytest.approx(s.after.time_s, abs=1e-6)
        assert c.after.levels == pytest.approx(s.after.levels, abs=1e-9)        # the same reading
        assert c.after.drives == pytest.approx(s.after.drives, abs=1e-9)
        cr, sr = c.info["readings"], s.info["readings"]
        assert [r[2] for r in cr] == pytest.approx([r[2] for r in sr], abs=1e-9)
        assert [r[1] for r in cr] == pytest.approx([r[1] for r in sr], abs=1e-6)
    imperfect = {world.actions[s.decision.action].name for s in sim_steps if s.reason == FAILED_BY_ITSELF}
    if variant == "lab_real" and policy == "oql":
        assert len(imperfect) >= 2                         # the seeds were chosen for it
    if variant == "low battery":
        assert any(s.info.get("depleted") for s in sim_steps)
        assert sum(bool(c.info.get("depleted")) for c in can_steps) == \
            sum(bool(s.info.get("depleted")) for s in sim_steps)


def test_a_failure_of_the_robots_own_board_is_no_experience_of_the_world(lab):
    """A skill that failed because a board did not answer is the robot's own failure, not the
    world's: the step says so, and no policy learns from it (maggie_hw/vocabulary.py, outcomes)."""
    from maggie_hw.decision.agent import Agent
    from maggie_hw.vocabulary import seeds_for

    class Forced:                                   # the robot's stack, asked for one move
        def __init__(self, env):
            self.env = env

        def step(self, action):
            return self.env.step(lab.action_index("go_to_player"))

    with manual_lab(lab, seed=1) as (env, hw):
        hw.silence("BASE")
        agent = Agent(lab, "oql", seeds_for(1)[1])
        step = take_step(Forced(env), agent, env.observation())
    assert (step.status, step.reason) == ("failed", "no acknowledgement")
    assert step.info[INFRASTRUCTURE] is True
    assert step.update is None and agent.updates == 0


def test_a_step_begins_where_its_skill_began_not_where_it_was_decided(lab):
    """Time the robot spends between deciding and starting (writing its journal, on a scaled
    clock) is no part of the skill: its experience and its log row begin at the skill's start,
    so the drives' growth over it is the growth per robot-second."""
    from maggie_hw.decision.agent import Agent
    from maggie_hw.service.state.step_rows import StepRows
    from maggie_hw.vocabulary import seeds_for

    with manual_lab(lab, seed=2) as (env, hw):
        agent = Agent(lab, "oql", seeds_for(2)[1])
        obs = env.observation()
        env.wait(7.0)                                    # the robot busy elsewhere
        step = take_step(env, agent, obs)
    assert step.start.time_s == pytest.approx(obs.time_s + 7.0, abs=1e-6)
    row = StepRows(lab).row(step, step.start.time_s)
    assert row["time_s"] + row["duration_s"] == pytest.approx(step.after.time_s, abs=1e-6)
    grown = row["drives_after"]["calm"] - row["drives"]["calm"]
    assert grown == pytest.approx(2.0 / 60 * row["duration_s"], abs=1e-9)


# -- skills and their failures -----------------------------------------------------------------
def test_every_frame_on_the_wire_decodes_with_the_dbc(lab):
    frames = []
    with manual_lab(lab, seed=2, scale=10.0, sniff=frames) as (env, hw):
        run_protocol(lab, policy_factory("random"), 2, env, hours={"explore": 0.25, "exploit": 0.0})
    db = load_database()
    names = set()
    for msg in frames:
        m = db.get_message_by_frame_id(msg.arbitration_id)
        m.decode(bytes(msg.data), decode_choices=True)          # raises on any mismatch
        assert len(msg.data) == m.length
        names.add(m.name)
    assert {"PC_Heartbeat", "BASE_Heartbeat", "BATTERY_Heartbeat", "IR_Heartbeat", "BASE_Command",
            "BASE_Status", "BATTERY_Status", "IR_Send", "IR_Ack", "IR_Sound"} <= names


def test_go_to_player_then_charge_until_full(lab):
    with manual_lab(lab, seed=1) as (env, hw):
        obs, info = act(env, "go_to_player")
        assert info["status"] == "succeeded" and info["ended_s"] - info["started_s"] == pytest.approx(30.0)
        assert env.machines.state_names() == {"player": "near_off", "music": "not_listening",
                                              "dock": "unplugged"}
        assert env.perception.battery == 98.5                   # 30 s at -3 %/min
        obs, info = act(env, "charge")
    # 30 s driving at -3 %/min (97 %), then 3 % at 2 %/min: 90 s
    assert info["status"] == "succeeded" and info["ended_s"] - info["started_s"] == pytest.approx(120.0)
    assert obs.drives[ENERGY] == 0.0 and env.machines.state_names()["player"] == "far"


def test_silenced_board_fails_the_skill_three_heartbeats_after_its_last(lab):
    with manual_lab(lab, seed=1) as (env, hw):
        act(env, "go_to_player")
        act(env, "play")
        before = env.observation()
        assert env.machines.state_names()["music"] == "listening"
        clock = env.clock
        clock.call_at(clock.now() + 10.05, lambda: hw.silence("BASE"))      # mid-dance
        obs, info = act(env, "dance")
        failed_at = clock.bus_now()
        last = env.drivers.base.last_heartbeat
    assert info["status"] == "failed" and info["reason"] == "board BASE lost"
    assert info["effects_applied"] == 0
    assert obs.drives[BOREDOM] > before.drives[BOREDOM]          # not satisfied: it kept growing
    assert env.health["BASE"] == "lost"
    assert last + 0.3 < failed_at <= last + 0.3 + LOOK + 1e-12     # the first look after it


def test_rebooted_board_is_a_reset_not_resumed_silently(lab):
    with manual_lab(lab, seed=1) as (env, hw):
        act(env, "go_to_player")
        act(env, "play")
        clock = env.clock
        clock.call_at(clock.now() + 20.05, lambda: hw.reboot("BASE"))
        obs, info = act(env, "dance")
        assert info["status"] == "failed" and info["reason"] == "board BASE reset"
        env.wait(1.0)                                           # operational heartbeats again
        assert env.health["BASE"] == "ready"
        obs, info = act(env, "charge")
    assert info["status"] == "succeeded"


def test_a_board_reset_during_a_skill_that_does_not_use_it_is_news_all_the_same(lab):
    """The IR emitter restarting while the base dances failed nothing (right) and left no
    line and no note (wrong): the changes of every board are kept for the service to say."""
    with manual_lab(lab, seed=1) as (env, hw):
        act(env, "go_to_player")
        act(env, "play")
        env.board_news.clear()                                  # the boards coming up
        clock = env.clock
        clock.call_at(clock.now() + 20.05, lambda: hw.reboot("IR"))
        obs, info = act(env, "dance")
    assert info["status"] == "succeeded"
    news = [(n.board, n.state, n.detail) for n in env.board_news]
    assert news[0] == ("IR", "reset", "boot-up heartbeat: the board restarted")
    assert ("IR", "ready", "operational again after a reset") in news


def test_unacknowledged_command_fails_after_three_periods(lab):
    with manual_lab(lab, seed=1) as (env, hw):
        act(env, "go_to_player")
        hw.faults.deaf.add("IR")                                # beats, but ignores commands
        obs, info = act(env, "play")
    assert info["status"] == "failed" and info["reason"] == "no acknowledgement"
    assert 0.3 < info["ended_s"] - info["started_s"] <= 0.3 + LOOK + 1e-12
    assert env.machines.state_names()["music"] == "not_listening"


def test_refused_ir_command_fails_play_and_leaves_the_music(lab):
    with manual_lab(lab, seed=1) as (env, hw):
        act(env, "go_to_player")
        hw.faults.refuse.add("IR")
        obs, info = act(env, "play")
        music = hw.world.states[lab.object_index("music")]
    assert info["status"] == "failed" and info["reason"] == "IR emitter refused the code"
    assert env.machines.state_names()["music"] == "not_listening"
    assert music == lab.state_index("music", "not_listening")


def test_a_player_that_ignores_play_fails_it_at_the_deadline(lab):
    """The IR code is acknowledged but the music never starts (the world's player is on a CD
    that ran out during the last play): play waits past its duration for the music, then
    fails at its deadline — time moves on to it, it never spins at the end of its duration."""
    with manual_lab(lab, seed=1) as (env, hw):
        act(env, "go_to_player")
        with hw.lock:
            hw.world.states[lab.object_index("player")] = lab.state_index("player", "near_on")
        obs, info = act(env, "play")
    spec = lab.actions[lab.action_index("play")]
    assert info["status"] == "failed" and info["reason"] == "deadline passed"
    assert info["ended_s"] - info["started_s"] == pytest.approx(spec.duration_s + 10.0, abs=LOOK + 1e-9)
    assert env.machines.state_names()["music"] == "not_listening"


def test_a_navigation_that_never_arrives_fails_at_the_generic_deadline(lab):
    """The base accepts the go-to and says "moving" for ever: the skill fails at twice its
    duration and 30 s — not at ten times that, nor never."""
    with manual_lab(lab, seed=1) as (env, hw):
        hw.faults.lose_next_navigation = True
        obs, info = act(env, "go_to_player")
        after = env.machines.state_names()["player"]
    spec = lab.actions[lab.action_index("go_to_player")]
    assert info["status"] == "failed" and info["reason"] == "deadline passed"
    assert info["ended_s"] - info["started_s"] == pytest.approx(2 * spec.duration_s + 30.0, abs=LOOK + 1e-9)
    assert after == "far"


def test_refused_base_command_fails_the_skill_with_that_reason(lab):
    with manual_lab(lab, seed=1) as (env, hw):
        hw.faults.refuse.add("BASE")
        obs, info = act(env, "go_to_player")
        hw.faults.refuse.discard("BASE")
        again, info2 = act(env, "go_to_player")
    assert info["status"] == "failed" and info["reason"] == "base refused the command"
    assert info["ended_s"] == info["started_s"]                # refused at once
    assert info2["status"] == "succeeded"


def test_failed_navigation_fails_go_to_player_halfway(lab):
    with manual_lab(lab, seed=1) as (env, hw):
        hw.faults.fail_next_navigation = True
        obs, info = act(env, "go_to_player")
        world_player = hw.world.states[lab.object_index("player")]
        again, info2 = act(env, "go_to_player")                # the fault was for one navigation
    assert info["status"] == "failed" and info["reason"] == "navigation failed"
    assert info["ended_s"] - info["started_s"] == pytest.approx(15.0)
    assert world_player == lab.state_index("player", "far")
    assert env.machines.state_names()["player"] == "near_off" and info2["status"] == "succeeded"


def test_a_charges_progress_is_the_batterys_way_to_full_not_its_nominal_time(lab):
    """The charge's nominal 30 s go by while it drives: the page showed 99 % for its whole
    charging. Its progress says where it is: on its way, then the level from where it began
    to the target."""
    seen = []
    with manual_lab(lab, seed=1) as (env, hw):
        act(env, "go_to_player")                                # 98.5 %, away from the dock
        env.on_pump = lambda: seen.append(env.current_skill.progress(env.clock.now())
                                          if env.current_skill is not None else None)
        obs, info = act(env, "charge")
    assert info["status"] == "succeeded"
    during = [p for p in seen if p is not None]
    notes = [note for _, note in during]
    assert notes[0] == "on its way to dock" and all(f is None for f, n in during if "way" in n)
    charging = [(f, n) for f, n in during if n.startswith("battery")]
    fractions = [f for f, _ in charging]
    assert charging and fractions == sorted(fractions) and max(fractions) <= 0.99
    assert fractions[0] < 0.2 and fractions[-1] > 0.8          # its way from 97 % to 100 %
    assert charging[-1][1].endswith("of 100") and charging[0][1].startswith("battery 97.0 ")


def test_stalled_charging_fails_charge_at_its_deadline(lab):
    with manual_lab(lab, seed=1) as (env, hw):
        act(env, "go_to_player")                                # 98.5 %
        hw.stall_charging()
        obs, info = act(env, "charge")                          # at the dock, but no current
        plugged = env.machines.state_names()["dock"]
        stalled_level = env.perception.battery
        hw.stall_charging(False)
        obs, info2 = act(env, "remain")
        charging_again = env.perception.battery
        obs, info3 = act(env, "go_to_player")                   # the base takes new commands
    # deadline: 3 x 30 s + 1.5 x the predicted (100 - 98) % (98.5 % in whole percent) at
    # 2 %/min (60 s) + 60 s
    assert info["status"] == "failed" and info["reason"] == "deadline passed"
    assert info["ended_s"] - info["started_s"] == pytest.approx(90.0 + 1.5 * 60.0 + 60.0, abs=1e-6)
    assert info["effects_applied"] == 0 and plugged == "plugged"
    assert stalled_level == 97.0 and charging_again == pytest.approx(99.0, abs=0.01)
    assert info2["status"] == "succeeded" and info3["status"] == "succeeded"


def test_garbage_frames_are_counted_never_raised(lab):
    with manual_lab(lab, seed=1) as (env, hw):
        hw.send_garbage(10_000)
        env.wait(1.0)
        drops = env.drivers.drops.snapshot()
        obs, info = act(env, "remain")                          # the loop goes on
        faults = list(env.faults)
    assert drops == {"unknown_id": 2500, "wrong_length": 2500, "out_of_range": 5000}
    assert info["status"] == "succeeded" and faults == []


# -- the base's watchdog, e-stop ---------------------------------------------------------------
def test_base_watchdog_stops_the_base_half_a_second_after_the_pc_heartbeat(lab):
    with manual_lab(lab, seed=1) as (env, hw):
        clock, base = env.clock, env.drivers.base
        base.go_to(1)                                           # the player's place (lab.toml)
        clock.advance(0.0)                                      # the command crosses the bus
        assert hw.nav == "moving"
        env.drivers.pc.stop_beating()
        deadline = hw.last_pc_heartbeat + 0.5
        clock.advance(deadline - clock.bus_now() - 1e-6)
        assert hw.nav == "moving" and hw.watchdog_trips == 0
        clock.advance(2e-6)
        assert hw.nav == "halted" and hw.watchdog_trips == 1 and hw.world.activity is None
        base.go_to(1)                                           # no heartbeat: it will not move
        clock.advance(0.0)
        assert hw.base_ack == "refused"


def test_estop_halts_at_once_and_latches_until_released(lab):
    with manual_lab(lab, seed=1) as (env, hw):
        clock = env.clock
        stopped = []

        def estop():
            env.engage_estop()
            stopped.append(clock.now())

        clock.call_at(clock.now() + 10.0, estop)               # a third of the way to the player
        obs, info = act(env, "go_to_player")
        nav = hw.nav
        assert info["status"] == "canceled" and info["reason"] == "e-stop"
        assert info["ended_s"] - info["started_s"] == pytest.approx(10.0)
        assert nav == "halted" and hw.world.states[lab.object_index("player")] == 0
        again, info2 = act(env, "go_to_player")                 # latched: nothing starts
        assert info2["status"] == "canceled" and info2["reason"] == "e-stop engaged"
        assert info2["ended_s"] == info2["started_s"]
        env.release_estop()
        last, info3 = act(env, "go_to_player")
    assert info3["status"] == "succeeded"


# -- a depletion, wherever it happens ------------------------------------------------------------
SLOW_BUS = 20.0          # bus time 20 times slower: fewer heartbeats over the 10 inactive minutes

def test_depletion_during_a_skill_fails_it_and_holds_the_robot_inactive(lab):
    with manual_lab(lab, seed=1, scale=SLOW_BUS) as (env, hw):
        act(env, "go_to_player")                                # unplugged, near the player
        low_battery(hw, 0.2)                                    # 8 s at -1.5 %/min
        obs, info = act(env, "idle")
        metrics = env.take_metrics()
        states = env.machines.state_names()
        obs, info2 = act(env, "remain")
    assert info["status"] == "failed" and info["reason"] == "battery depleted"
    assert info["depleted"] and metrics.depletions == 1
    assert states["dock"] == "plugged" and states["player"] == "far"     # carried to the dock
    assert info["ended_s"] - info["started_s"] == pytest.approx(8.0 + INACTIVE_S)
    assert info2["status"] == "succeeded" and not info2["depleted"]


def test_depletion_between_skills_is_counted_once_and_sat_out(lab):
    """Just before a skill starts: the step waits out the inactive time and is rejected."""
    with manual_lab(lab, seed=1, scale=SLOW_BUS) as (env, hw):
        act(env, "go_to_player")
        low_battery(hw, 0.2)
        env.wait(10.0)                                          # no skill: depleted at +8 s
        depleted_at = env.time_s - 2.0
        assert env.metrics.depletions == 1
        obs, info = act(env, "idle")
        obs, info2 = act(env, "remain")
        metrics = env.take_metrics()
    assert info["status"] == "rejected" and info["reason"] == INACTIVE and info["depleted"]
    assert info["ended_s"] == pytest.approx(depleted_at + INACTIVE_S)
    assert info2["status"] == "succeeded" and not info2["depleted"]
    assert info2["started_s"] == pytest.approx(depleted_at + INACTIVE_S)
    assert metrics.depletions == 1


def test_depletion_while_paused_is_reported_by_the_next_step(lab):
    """A pause (no steps) longer than the inactive time: the next skill runs at once, and its
    step carries the depletion."""
    with manual_lab(lab, seed=1, scale=SLOW_BUS) as (env, hw):
        act(env, "go_to_player")
        low_battery(hw, 0.2)
        env.wait(700.0)
        obs, info = act(env, "remain")
        obs, info2 = act(env, "remain")
        metrics = env.take_metrics()
    assert info["status"] == "succeeded" and info["depleted"]
    assert not info2["depleted"] and metrics.depletions == 1


def test_depletion_while_estopped(lab):
    with manual_lab(lab, seed=1, scale=SLOW_BUS) as (env, hw):
        act(env, "go_to_player")
        env.engage_estop()
        low_battery(hw, 0.2)
        env.wait(30.0)
        depleted_at = env.time_s - 22.0
        obs, info = act(env, "remain")                          # inactive first, then e-stopped
        obs, info2 = act(env, "remain")
        env.release_estop()
        obs, info3 = act(env, "remain")
        metrics = env.take_metrics()
    assert info["status"] == "rejected" and info["reason"] == INACTIVE and info["depleted"]
    assert info["ended_s"] == pytest.approx(depleted_at + INACTIVE_S)
    assert info2["status"] == "canceled" and info2["reason"] == "e-stop engaged"
    assert info3["status"] == "succeeded"
    assert metrics.depletions == 1 and not info2["depleted"] and not info3["depleted"]


def test_a_surprise_is_counted_each_time_and_a_late_effect_of_the_last_skill_is_none(lab):
    """Two breaks that passed every test: a surprise counted once however often it happened,
    and a late effect of the last skill, seen between skills, called a surprise."""
    from maggie_hw.robot.surprises import IDLE, Surprises

    music, player, dock = (lab.object_index(o) for o in ("music", "player", "dock"))

    def states(music_state: str) -> tuple[int, ...]:
        out = [0] * len(lab.objects)
        out[player] = lab.state_index("player", "near_off")
        out[dock] = lab.state_index("dock", "unplugged")
        out[music] = lab.state_index("music", music_state)
        return tuple(out)
    quiet, playing = states("not_listening"), states("listening")
    seen = Surprises(lab)
    go_to, play = lab.action_index("go_to_player"), lab.action_index("play")
    for t in (10.0, 20.0, 30.0):                   # the music starting during a go-to: 3 times
        assert len(seen.check(quiet, playing, go_to, None, t)) == 1
    [report] = seen.report()
    assert (report["during"], report["count"], report["first_s"]) == ("go_to_player", 3, 10.0)
    assert seen.check(quiet, playing, None, play, 40.0) == []          # play's own, seen late
    [late] = seen.check(quiet, playing, None, go_to, 50.0)             # after a go-to: a surprise
    assert late.during == IDLE
