"""MaskablePPO (sb3-contrib) on the simulated lab: the alternative a Gymnasium user would pick.

Trains sb3-contrib's ``MaskablePPO`` on ``maggie/Lab-v0`` — the fast simulator of the scenario
the robot is told (the *prior*) — with the feasible actions masked (``action_masks()``), then
acts with it, deterministically, on any world of the same structure: ``ppo_policy`` is a
policy of the decision package's kind, so ``run_protocol`` runs it like any learner. It does
not learn on the robot: what it knows is what the prior taught it. ``bench/sim_to_robot.py``
sets it beside ``model-based`` on a world the robot is not told, per robot-hour.

    pip install 'maggie-hw[rl]'          # stable-baselines3, sb3-contrib (and PyTorch)
    python bench/ppo.py [--scenario lab] [--steps 100000] [--seed 0] [-o ppo.zip] [--eval-seeds 5]

prints the training time and robot-hours of experience, then the secure fraction of the
trained policy over ``--eval-seeds`` 12 h runs on the scenario it was trained on.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from maggie_hw.decision.layout import Actions
from maggie_hw.decision.observation import Observation
from maggie_hw.decision.policies import Policy
from maggie_hw.loop.experiment import PolicyFactory, run_protocol
from maggie_hw.loop.stats import mean_ci95
from maggie_hw.scenario import load_scenario
from maggie_hw.scenario.model import Scenario, StateVector
from maggie_hw.sim.env import SimEnv
from maggie_hw.sim.gym import MaggieEnv


class CountedEnv(MaggieEnv):
    """The lab as Gymnasium sees it, counting the robot time its steps took (experience)."""

    robot_s = 0.0

    def step(self, action: Any) -> tuple[dict[str, Any], float, bool, bool, dict[str, Any]]:
        out = super().step(action)
        self.robot_s += out[4].get("duration_s", 0.0)
        return out


def train(scenario: str | Scenario, steps: int, seed: int, path: Path) -> dict[str, float]:
    """Train MaskablePPO on ``scenario`` for ``steps`` decisions; save it to ``path``."""
    from sb3_contrib import MaskablePPO

    env = CountedEnv(scenario, max_hours=12.0)
    model = MaskablePPO("MultiInputPolicy", env, seed=seed, verbose=0, device="cpu")
    start = time.perf_counter()
    model.learn(total_timesteps=steps)
    wall = time.perf_counter() - start
    model.save(path)
    return {"wall_s": wall, "steps": float(model.num_timesteps), "robot_h": env.robot_s / 3600.0}


class PpoPolicy(Policy):
    """A trained MaskablePPO acting: the masked argmax of its policy, never learning."""

    name = "ppo"
    tables = None

    def __init__(self, scenario: Scenario, path: Path) -> None:
        import torch
        from sb3_contrib import MaskablePPO

        torch.set_num_threads(1)            # one small network, one decision at a time
        self.scenario = scenario
        self.model = MaskablePPO.load(path, device="cpu")
        self.n = len(scenario.actions)

    def values(self, inner: int, states: StateVector, feasible: Sequence[int]) -> list[float]:
        return [0.0] * len(feasible)

    def choose(self, obs: Observation, feasible: Actions,
               exploring: bool) -> tuple[int, list[float]] | None:
        mask = np.zeros(self.n, dtype=bool)
        chosen = [int(a) for a in feasible]
        mask[chosen] = True
        seen = {"states": np.array(obs.states, dtype=np.int64),
                "drives": np.array(obs.drives, dtype=np.float64),
                "levels": np.array(obs.levels, dtype=np.float64)}
        action, _ = self.model.predict(seen, action_masks=mask, deterministic=True)
        return chosen.index(int(action)), [0.0] * len(chosen)

    def learn(self, action: int, inner: int, states: StateVector, reward: float,
              inner_next: int, states_next: StateVector, alpha: float,
              gamma: float) -> tuple[float, float]:
        return 0.0, 0.0


def ppo_policy(path: Path) -> PolicyFactory:
    def factory(world: Scenario, seed: Any) -> Policy:
        return PpoPolicy(world, path)
    return factory


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--scenario", default="lab")
    p.add_argument("--steps", type=int, default=100_000)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("-o", "--output", default="ppo.zip")
    p.add_argument("--eval-seeds", type=int, default=5)
    a = p.parse_args()
    scenario = load_scenario(a.scenario)
    out = Path(a.output)
    done = train(scenario, a.steps, a.seed, out)
    print(f"ppo: MaskablePPO on {scenario.name}, {done['steps']:.0f} decisions ({done['robot_h']:.0f} "
          f"robot-hours of experience) in {done['wall_s']:.0f} s -> {out}")
    fractions = []
    for s in range(1000, 1000 + a.eval_seeds):
        result = run_protocol(scenario, ppo_policy(out), s, SimEnv(scenario),
                              hours={"explore": 6.0, "exploit": 6.0})
        m = [result.phases["explore"], result.phases["exploit"]]
        fractions.append(sum(x.secure_s for x in m) / max(sum(x.duration_s for x in m), 1e-9))
    mean, ci = mean_ci95(fractions)
    print(f"ppo: secure {100 * mean:.1f} ± {100 * ci:.1f} % over {a.eval_seeds} runs of 12 h on "
          f"{scenario.name} (seeds it was not trained on)")


if __name__ == "__main__":
    main()
