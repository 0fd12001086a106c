"""What the service's status says of the robot, and its one line for systemd and the console.

The status is a plain dict (the control socket's ``status`` reply, the dashboard's stream):
the robot's side here — drives, motivations and the dominant one, object states, the skill
running and how far, wellbeing, the boards, dropped frames, lag, the moves the world made
that the scenario says it cannot — and the service's own
(its state, holds, bus, plans) added by the service.
"""

from __future__ import annotations

from typing import Any

from maggie_hw import __version__
from maggie_hw.decision.agent import Agent
from maggie_hw.decision.observation import Observation
from maggie_hw.robot.env import RobotEnv
from maggie_hw.scenario.model import Scenario
from maggie_hw.service.state.learning_store import LearningStore


def robot_status(env: RobotEnv, agent: Agent, obs: Observation) -> dict[str, Any]:
    s = agent.scenario
    mots = agent.motivation.motivations(obs.drives, obs.states)
    run, skill = env.current, env.current_skill
    skill_info = None
    if run is not None and skill is not None:
        progress, note = skill.progress(env.clock.now())
        skill_info = {"action": run.action, "state": run.state, "progress": progress, "note": note}
    return {
        "phase": agent.phase, "updates": agent.updates, "robot_s": obs.time_s,
        "drives": {d.name: v for d, v in zip(s.drives, obs.drives)},
        "motivations": dict(zip(s.motivations, mots)),
        "drive_motivation": {d.name: s.motivations[d.motivation] for d in s.drives},
        "dominant": s.inner_states[agent.inner_state(obs)],
        "states": s.state_names(obs.states), "skill": skill_info,
        "levels": {lv.name: v for lv, v in zip(s.levels, env.perception.levels())},
        "wellbeing": agent.wellbeing.value(obs.drives), "secure": s.secure,
        "estop": env.estop.is_set(), "boards": dict(env.health),
        "dropped_frames": env.drivers.drops.snapshot(),
        "unexpected": env.surprises.report(),
        "lag": env.lag.report(env.clock.scale),
    }


VERSIONED = {"program": f"maggied {__version__}"}       # the start line's name for the program


def start_line(prior: Scenario, agent: Agent, store: LearningStore, plan_in_use: str) -> str:
    """The service's first line on stdout, said as ``maggied VERSION: ...`` (:data:`VERSIONED`):
    what it runs, and where its state stood."""
    p = store.progress
    where = f"resumed at update {p.updates} ({store.replayed} replayed from the journal), " \
        if p.updates or store.loads else "a new state, "
    return (f"scenario {prior.name}, policy {agent.policy.name}, {where}"
            f"phase {agent.phase}{plan_in_use}")


def systemd_line(st: dict[str, Any]) -> str:
    """The line systemd shows as the unit's STATUS."""
    skill = (st.get("skill") or {}).get("action", "-")
    line = (f"{st.get('phase', '?')}: dominant {st.get('dominant', '?')}, skill {skill}, "
            f"Wb {st.get('wellbeing', float('nan')):.2f}, {st.get('updates', 0)} updates")
    return f"{st['state']}: {st['problem']}; {line}" if st.get("problem") else line
