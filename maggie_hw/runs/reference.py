"""The paper's experiment written out in one function, to read top to bottom: Object
Q-Learning on a simulated world, explore then exploit, nothing hidden behind a class.

It builds on nothing but the equations' own functions (the decision package's) and the world
(``sim.env.SimEnv``); the fast path — ``Agent``, ``ObjectQPolicy`` with its collateral sums
kept up to date, ``take_step``, ``run_protocol`` — is the same robot made quick and
reusable, and ``tests/test_reference_run.py`` holds them equal, number for number, on worlds
exact and not. The equations are the paper's (``docs/architecture.md`` maps them to code).
"""

from __future__ import annotations

from maggie_hw.decision.layout import ActionLayout
from maggie_hw.decision.learning import oql_value, q_update
from maggie_hw.decision.motivation import MotivationModel
from maggie_hw.decision.qtables import ObjectQTables
from maggie_hw.decision.schedule import PHASES, phase_rules
from maggie_hw.decision.selection import boltzmann_choice
from maggie_hw.scenario.model import Scenario
from maggie_hw.sim.env import SimEnv
from maggie_hw.vocabulary import PhaseMetrics, learned_from, seeds_for


def reference_oql(world: Scenario, seed: int,
                  hours: dict[str, float] | None = None) -> tuple[dict[str, PhaseMetrics], ObjectQTables]:
    """One run of the protocol: each phase's metrics (Table 3's figures) and the Q-tables."""
    p = world.personality
    world_seed, rng = seeds_for(seed)           # the world's stream, and the robot's own
    env = SimEnv(world)
    obs, _ = env.reset(seed=world_seed)

    layout = ActionLayout(world)                # which actions each object has, where feasible
    q = ObjectQTables(layout, p.initial_q)      # Q_i(inner, s_i, a): one table per object i
    motivation = MotivationModel(world)         # drives and stimuli -> motivations (eqs 12-13)
    rules = phase_rules(p)                      # explore: eq 16's temperature; exploit: fixed
    updates = 0
    metrics: dict[str, PhaseMetrics] = {}

    for phase in PHASES:
        rule = rules[phase]
        length_h = rule.hours if hours is None or phase not in hours else hours[phase]
        end = env.time_s + length_h * 3600.0
        env.take_metrics()                      # the phase's integrals start here
        decisions = 0
        while env.time_s < end:                 # the skill running at the end finishes inside
            # perceive: the inner state is the dominant motivation (0: none above zero)
            inner = motivation.dominant(obs.drives, obs.states)
            # select: Boltzmann over the feasible actions' Q-values (eqs 15-16)
            feasible = layout.feasible(obs.states)
            values = [q.value(a, inner, obs.states) for a in feasible]
            t = rule.temperature(values, p.temperature_floor)
            action = feasible[boltzmann_choice(values, t, rng.random())]
            # act: the skill runs in the world; the reward is the change of wellbeing (eq 14)
            after, reward, _, _, info = env.step(action)
            decisions += 1
            # learn, from a skill that ran (succeeded or failed by itself)
            if learned_from(info):
                obj = layout.action_obj[action]
                inner_next = motivation.dominant(after.drives, after.states)
                alpha = rule.alpha(updates if rule.fixed_alpha is None else 0, p)
                # V_i(s'): the object's best next value plus every other object's change (10-11)
                v = oql_value(q, obj, inner, obs.states, inner_next, after.states)
                cell = (inner, obs.states[obj], layout.action_local[action])
                q.tables[obj][cell] = q_update(float(q.tables[obj][cell]), reward, v, alpha, p.gamma)  # (9)
                q.changed()
                updates += 1
            obs = after
        metrics[phase] = env.take_metrics()
        metrics[phase].decisions = decisions
    return metrics, q
