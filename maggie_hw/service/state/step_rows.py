"""A step as the decision log keeps it: what the robot perceived, what it chose, what came
of it, and the update it made, by name — one row, built once, for the log and the live view."""

from __future__ import annotations

from typing import Any

from maggie_hw.decision.motivation import MotivationModel
from maggie_hw.decision.observation import kept_readings
from maggie_hw.decision.wellbeing import Wellbeing
from maggie_hw.loop.step import Step
from maggie_hw.scenario.model import Scenario
from maggie_hw.vocabulary import INFRASTRUCTURE


class StepRows:
    """Turns a step of a run on ``scenario`` into its decision-log row."""

    def __init__(self, scenario: Scenario) -> None:
        self.scenario = scenario
        self.wellbeing = Wellbeing.of(scenario)
        self.motivation = MotivationModel(scenario)

    def row(self, step: Step, robot_s: float) -> dict[str, Any]:
        """``robot_s``: the step's start (in the service, over all its lives). What it had
        before is the world when the skill began (``step.start``), as its duration counts."""
        s = self.scenario
        obs, after, info, decision, update = step.start, step.after, step.info, step.decision, step.update
        wb = self.wellbeing
        mots = self.motivation.motivations(obs.drives, obs.states)
        row = {
            "time_s": robot_s, "duration_s": info["duration_s"], "phase": step.phase,
            "drives": {d.name: v for d, v in zip(s.drives, obs.drives)},
            "drives_after": {d.name: v for d, v in zip(s.drives, after.drives)},
            "levels": {lv.name: v for lv, v in zip(s.levels, obs.levels)},
            "levels_after": {lv.name: v for lv, v in zip(s.levels, after.levels)},
            "motivations": dict(zip(s.motivations, mots)),
            "dominant": s.inner_states[decision.inner],
            "states": s.state_names(obs.states), "states_after": s.state_names(after.states),
            "action": s.actions[decision.action].name, "status": step.status,
            "reason": step.reason, "reward": step.reward,
            "wellbeing": wb.value(obs.drives), "wellbeing_after": wb.value(after.drives),
            "wb_integral": info["wb_integral"], "secure_s": info["secure_s"],
            "depleted": int(bool(info.get("depleted"))),
            "readings": [[s.levels[li].name, tr - obs.time_s, y]          # those the learner kept
                         for li, tr, y in kept_readings(info.get("readings", ()))],
            "world": int(not info.get(INFRASTRUCTURE, False)),
            "unexpected": info.get("unexpected", []),
            "moves": None if info.get("moves") is None else [
                [s.objects[o].name, s.objects[o].states[to], t - obs.time_s] for o, to, t in info["moves"]],
            "update_index": None, "q_object": None, "q_inner": None, "q_state": None, "q_after": None,
        }
        if update is not None:
            spec = s.actions[update.action]
            o = s.objects[spec.obj]
            row.update(update_index=update.index, q_object=o.name, q_inner=s.inner_states[update.inner],
                       q_state=o.states[update.states[spec.obj]], q_after=update.q_after)
        return row
