"""Any scenario as a Gymnasium environment: ``gymnasium.make("maggie/Lab-v0", scenario=...)``.

Importing this module registers ``maggie/Lab-v0`` (Gymnasium's own convention for packages
outside it). The environment is the fast simulated lab:

- actions: ``Discrete(n)``, the scenario's actions in its order; ``info["action_mask"]``
  (as Taxi's) marks the feasible ones. An infeasible action is rejected: no time passes, the
  reward is 0, ``info["status"]`` says so.
- observations: a ``Dict`` of ``states`` (``MultiDiscrete``: one state per object),
  ``drives`` (``Box`` from 0 to each drive's saturation) and ``levels`` (``Box`` between each
  level's bounds: the battery).
- reward: eq 14, the change of wellbeing over the skill.
- the robot lives on: never ``terminated``; ``truncated`` once ``max_hours`` of robot time
  have passed, or after ``max_steps`` steps — rejected ones count: they take no robot time,
  so a policy that repeats an infeasible action would otherwise never end its episode (the
  registration's ``max_episode_steps`` is the same bound).
- ``action_masks()`` is the mask as sb3-contrib's ``MaskablePPO`` asks for it (booleans);
  ``action_mask()`` the same as 0/1, as in ``info``.
- ``info``: ``action_mask``; ``time_s`` (robot time after the step); ``status`` (succeeded,
  failed, rejected) and ``reason``; ``duration_s`` (robot seconds the skill took),
  ``secure_s`` (of them, seconds with Wb above the secure line), ``wb_integral`` (the integral
  of Wb over them: the mean Wb is ``wb_integral / duration_s``) and ``depleted`` (the battery
  ran flat during it) — the integrals Table 3 is made of.
- render modes: ``ansi`` (a line of text) and ``rgb_array`` (the drives as bars, for video
  recorders such as SB3's).
"""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces

from maggie_hw.decision.layout import ActionLayout
from maggie_hw.decision.observation import Observation
from maggie_hw.scenario import Scenario, load_scenario
from maggie_hw.sim.env import SimEnv

ENV_ID = "maggie/Lab-v0"


MAX_STEPS = 20_000     # per episode: a 12 h episode of the lab takes about 1,500 decisions


class MaggieEnv(gymnasium.Env[dict[str, Any], np.int64]):
    metadata = {"render_modes": ["ansi", "rgb_array"], "render_fps": 4}   # frames of a video: steps

    def __init__(self, scenario: str | Scenario = "lab", max_hours: float = 12.0,
                 render_mode: str | None = None, max_steps: int = MAX_STEPS) -> None:
        self.scenario = load_scenario(scenario) if isinstance(scenario, str) else scenario
        if not max_hours > 0:
            raise ValueError(f"max_hours must be > 0, got {max_hours!r}")
        if not max_steps > 0:
            raise ValueError(f"max_steps must be > 0, got {max_steps!r}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode {render_mode!r}: expected one of {self.metadata['render_modes']}")
        self.max_s = max_hours * 3600.0
        self.max_steps = max_steps
        self._steps = 0
        self.render_mode = render_mode
        self.sim = SimEnv(self.scenario)
        self.layout = ActionLayout(self.scenario)
        s = self.scenario
        self.action_space = spaces.Discrete(len(s.actions))
        self.observation_space: spaces.Space[dict[str, Any]] = spaces.Dict({
            "states": spaces.MultiDiscrete([len(o.states) for o in s.objects]),
            "drives": spaces.Box(0.0, np.array([d.saturation for d in s.drives]), dtype=np.float64),
            "levels": spaces.Box(np.array([lv.minimum for lv in s.levels]),
                                 np.array([lv.maximum for lv in s.levels]),
                                 shape=(len(s.levels),), dtype=np.float64),
        })
        self._obs: Observation | None = None

    def _observe(self, obs: Observation) -> dict[str, Any]:
        self._obs = obs
        return {"states": np.array(obs.states, dtype=np.int64),
                "drives": np.array(obs.drives, dtype=np.float64),
                "levels": np.array(obs.levels, dtype=np.float64)}

    def action_mask(self) -> np.ndarray:
        mask = np.zeros(len(self.scenario.actions), dtype=np.int8)
        if self._obs is not None:
            mask[list(self.layout.feasible(self._obs.states))] = 1
        return mask

    def action_masks(self) -> np.ndarray:
        """The feasible actions as booleans: what sb3-contrib's MaskablePPO calls."""
        return self.action_mask().astype(bool)

    def reset(self, *, seed: int | None = None,
              options: dict[str, Any] | None = None) -> tuple[dict[str, Any], dict[str, Any]]:
        super().reset(seed=seed)
        self._steps = 0
        obs, _ = self.sim.reset(seed=int(self.np_random.integers(2**63)))
        observation = self._observe(obs)
        return observation, {"action_mask": self.action_mask(), "time_s": obs.time_s}

    def step(self, action: Any) -> tuple[dict[str, Any], float, bool, bool, dict[str, Any]]:
        if not self.action_space.contains(action):
            raise ValueError(f"action {action!r} is not in {self.action_space}")
        obs, reward, _, _, info = self.sim.step(int(action))
        observation = self._observe(obs)
        out: dict[str, Any] = {"action_mask": self.action_mask(), "time_s": obs.time_s,
               **{k: info[k] for k in ("status", "reason", "duration_s", "secure_s", "wb_integral",
                                       "depleted") if k in info}}
        self._steps += 1
        truncated = obs.time_s >= self.max_s or self._steps >= self.max_steps
        return observation, float(reward), False, truncated, out

    def render(self) -> str | np.ndarray | None:
        if self._obs is None or self.render_mode is None:
            return None
        if self.render_mode == "rgb_array":
            return self._bars()
        s, obs = self.scenario, self._obs
        states = ", ".join(f"{k} {v}" for k, v in s.state_names(obs.states).items())
        drives = ", ".join(f"{d.name} {v:.1f}" for d, v in zip(s.drives, obs.drives))
        return f"{obs.time_s / 60:8.1f} min  {states}  |  {drives}"


    def _bars(self, height: int = 64, bar: int = 24) -> np.ndarray:
        """The drives as bars, one per drive (full: saturated)."""
        assert self._obs is not None
        s, obs = self.scenario, self._obs
        fills = [v / d.saturation if d.saturation else 0.0 for d, v in zip(s.drives, obs.drives)]
        image = np.full((height, bar * len(fills), 3), 255, dtype=np.uint8)
        for i, f in enumerate(fills):
            top = height - int(round(min(max(f, 0.0), 1.0) * height))
            image[top:, i * bar + 2:(i + 1) * bar - 2] = (200, 60, 60)
        return image


def register() -> None:
    if ENV_ID not in gymnasium.registry:
        gymnasium.register(id=ENV_ID, entry_point=f"{__name__}:MaggieEnv", kwargs={"scenario": "lab"},
                           max_episode_steps=MAX_STEPS)


register()
