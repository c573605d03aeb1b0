"""The rewards known as functions of observations (``observation_reward_fn``) equal the envs' own, step by step."""

import gymnasium as gym
import numpy as np
import pytest

import sb3_naf  # noqa: F401  (registers the sb3_naf/ envs)
from sb3_naf.dynamics.rewards import observation_reward_fn


@pytest.mark.parametrize(
    "env_id", ["Reacher-v5", "sb3_naf/CartpoleSwingup-v0", "sb3_naf/Reacher3FixedTarget-v0", "sb3_naf/Peg-v0"]
)
def test_observation_rewards_equal_the_envs(env_id: str) -> None:
    reward_fn = observation_reward_fn(env_id)
    assert reward_fn is not None
    env = gym.make(env_id)
    env.action_space.seed(0)
    obs, _ = env.reset(seed=0)
    observations, actions, next_observations, rewards = [], [], [], []
    for _ in range(150):
        action = env.action_space.sample()
        next_obs, reward, terminated, truncated, _ = env.step(action)
        observations.append(obs), actions.append(action), next_observations.append(next_obs), rewards.append(reward)
        obs = env.reset()[0] if terminated or truncated else next_obs
    predicted = reward_fn(np.array(observations), np.array(actions, dtype=np.float64), np.array(next_observations))
    np.testing.assert_allclose(predicted, rewards, rtol=0, atol=1e-6)


def test_envs_whose_observation_misses_the_reward_have_none() -> None:
    assert observation_reward_fn("HalfCheetah-v5") is None and observation_reward_fn("sb3_naf/Gripper-v0") is None


def test_peg_observation_reward_pays_the_success_and_alignment_terms() -> None:
    """Peg's scripted insertion: the steps with the peg inserted carry the success bonus, and the reward of the
    observations equals the env's on all of them."""
    reward_fn = observation_reward_fn("sb3_naf/Peg-v0")
    assert reward_fn is not None
    env = gym.make("sb3_naf/Peg-v0")
    controller = env.unwrapped.make_scripted_controller()
    obs, _ = env.reset(seed=0)
    controller.reset()
    observations, actions, next_observations, rewards, inserted = [], [], [], [], 0
    for _ in range(100):
        action = controller(obs)
        next_obs, reward, _, _, info = env.step(action)
        inserted += info["is_success"]
        observations.append(obs), actions.append(action), next_observations.append(next_obs), rewards.append(reward)
        obs = next_obs
    assert inserted > 10
    predicted = reward_fn(np.array(observations), np.array(actions, dtype=np.float64), np.array(next_observations))
    np.testing.assert_allclose(predicted, rewards, rtol=0, atol=1e-9)
