"""The simulated lab as a real Gymnasium environment, checked by Gymnasium's own checker, and
learned on through the Gymnasium API alone."""

import gymnasium as gym
import numpy as np
from gymnasium.utils.env_checker import check_env

import maggie_hw.sim.gym  # noqa: F401  (registers maggie/Lab-v0)
from maggie_hw.decision.agent import Agent
from maggie_hw.decision.observation import Observation
from maggie_hw.scenario import load_scenario

from conftest import GLASS


def test_gymnasiums_checker_passes_for_the_lab_and_another_world():
    for scenario in ("lab", str(GLASS)):
        env = gym.make("maggie/Lab-v0", scenario=scenario, max_hours=1.0)
        check_env(env.unwrapped, skip_render_check=True)


def test_spaces_mask_reward_and_truncation():
    env = gym.make("maggie/Lab-v0", max_hours=0.05)
    obs, info = env.reset(seed=3)
    assert env.observation_space.contains(obs) and env.action_space.n == 7
    lab = load_scenario("lab")
    assert info["action_mask"].tolist() == [1, 0, 0, 0, 0, 0, 1]          # go_to_player, remain
    play = lab.action_index("play")
    same, reward, terminated, truncated, info = env.step(play)            # masked: rejected
    assert info["status"] == "rejected" and reward == 0.0 and info["time_s"] == 0.0
    steps = 0
    while not truncated:
        a = int(np.flatnonzero(info["action_mask"])[0])
        obs, reward, terminated, truncated, info = env.step(a)
        assert not terminated and env.observation_space.contains(obs)
        steps += 1
    assert info["time_s"] >= 0.05 * 3600 and steps > 1
    again, _ = env.reset(seed=3)
    first, _ = gym.make("maggie/Lab-v0").reset(seed=3)
    assert all(np.array_equal(again[k], first[k]) for k in first)


def test_object_q_learning_learns_through_the_gymnasium_api_alone():
    """OQL's agent, fed only what reset/step return, learns the paper's chain (§9)."""
    lab = load_scenario("lab")
    env = gym.make("maggie/Lab-v0", max_hours=6.0)
    agent = Agent(lab, "oql", np.random.default_rng(0))

    def observation(o):
        return Observation(tuple(int(x) for x in o["states"]), tuple(float(x) for x in o["drives"]),
                           0.0, tuple(float(x) for x in o["levels"]))

    o, info = env.reset(seed=0)
    obs = observation(o)
    truncated = False
    while not truncated:
        decision = agent.decide(obs)
        o, reward, _, truncated, info = env.step(decision.action)
        after = observation(o)
        if info["status"] in ("succeeded", "failed"):
            agent.learn(obs, decision.action, reward, after, info)
        obs = after
    fun = 1 + lab.motivations.index("fun")

    def greedy(states):
        feasible = agent.layout.feasible(states)
        return lab.actions[feasible[int(np.argmax(agent.policy.values(fun, states, feasible)))]].name

    assert [greedy((0, 1, 1)), greedy((1, 1, 0)), greedy((2, 0, 0))] == ["go_to_player", "play", "dance"]


def test_an_episode_ends_even_on_rejected_actions_and_the_mask_is_maskableppos():
    """An unmasked PPO's greedy policy repeated one rejected action 20,000 times at robot time
    0 and the episode never ended (SB3's evaluate_policy would hang): rejected steps count
    toward the episode's bound. sb3-contrib asks for ``action_masks()``."""
    env = gym.make("maggie/Lab-v0")
    assert env.spec.max_episode_steps == maggie_hw.sim.gym.MAX_STEPS
    bounded = gym.make("maggie/Lab-v0", max_steps=50)
    obs, info = bounded.reset(seed=0)
    play = load_scenario("lab").action_index("play")
    assert not info["action_mask"][play]
    steps, truncated = 0, False
    while not truncated and steps < 1000:
        obs, reward, terminated, truncated, info = bounded.step(play)
        assert info["status"] == "rejected" and info["time_s"] == 0.0
        steps += 1
    assert truncated and steps == 50
    masks = bounded.unwrapped.action_masks()
    assert masks.dtype == bool and masks.tolist() == info["action_mask"].astype(bool).tolist()


def test_both_render_modes_and_no_warning_from_a_video_recorder(recwarn):
    """``make_vec_env`` asks for ``render_mode="rgb_array"``: it warned, not in ['ansi']."""
    env = gym.make("maggie/Lab-v0", render_mode="rgb_array")
    env.reset(seed=0)
    image = env.render()
    assert image.dtype == np.uint8 and image.ndim == 3 and image.shape[2] == 3
    assert not [w for w in recwarn if "render" in str(w.message)]
    text = gym.make("maggie/Lab-v0", render_mode="ansi")
    text.reset(seed=0)
    assert "min" in text.render()
