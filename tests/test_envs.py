"""The paper's task domains (sb3_naf/envs): Gymnasium / SB3 env checks, determinism, the state-space contract
(observation and reward as functions of MuJoCo state vectors, exact replay from a restored state), action
validation, rendering, and a scripted controller that beats random actions."""

import warnings

import gymnasium as gym
import mujoco
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

from sb3_naf.envs import ENV_SPECS, NAFMujocoEnv

ENV_IDS = list(ENV_SPECS)


def rollout(env: gym.Env, seed: int, n_steps: int, action_seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(action_seed)
    obs, _ = env.reset(seed=seed)
    observations, rewards = [obs], []
    low, high = env.action_space.low, env.action_space.high
    for _ in range(n_steps):
        obs, reward, terminated, truncated, _ = env.step(rng.uniform(low, high).astype(np.float32))
        observations.append(obs)
        rewards.append(reward)
        if terminated or truncated:
            break
    return np.array(observations), np.array(rewards)


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_registered_and_contract(env_id: str) -> None:
    env = gym.make(env_id)
    assert isinstance(env.unwrapped, NAFMujocoEnv)
    assert env.spec is not None and env.spec.max_episode_steps == ENV_SPECS[env_id][1]
    assert isinstance(env.action_space, gym.spaces.Box) and np.all(np.isfinite(env.action_space.low))
    assert env.observation_space.dtype == np.float64
    env.close()


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_check_env(env_id: str) -> None:
    env = gym.make(env_id)
    with warnings.catch_warnings():
        # check_env warns about the (unavoidable) unbounded float64 observation space; anything else is a failure.
        warnings.filterwarnings("ignore", message=".*infinity.*")
        gym_check_env(env.unwrapped, skip_render_check=True)
        sb3_check_env(env, warn=True)
    env.close()


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_same_seed_same_trajectory(env_id: str) -> None:
    env = gym.make(env_id)
    obs_a, rew_a = rollout(env, seed=3, n_steps=30)
    obs_b, rew_b = rollout(env, seed=3, n_steps=30)
    obs_c, _ = rollout(env, seed=4, n_steps=30)
    np.testing.assert_array_equal(obs_a, obs_b)
    np.testing.assert_array_equal(rew_a, rew_b)
    assert not np.array_equal(obs_a[0], obs_c[0]), "different seeds should give different starts"
    env.close()


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_reward_and_observation_are_functions_of_state(env_id: str) -> None:
    env = gym.make(env_id)
    base: NAFMujocoEnv = env.unwrapped  # type: ignore[assignment]
    env.reset(seed=1)
    rng = np.random.default_rng(1)
    states, actions, next_states, rewards = [], [], [], []
    for _ in range(40):
        # Actions partly outside the bounds: the reward function must clip them as step() does.
        action = 1.3 * rng.uniform(env.action_space.low, env.action_space.high)
        state = base.get_sim_state()
        obs, reward, terminated, _, _ = env.step(action)
        next_state = base.get_sim_state()
        np.testing.assert_array_equal(base.observation_from_state(next_state[None])[0], obs)
        assert base.terminated(next_state[None])[0] == terminated
        states.append(state)
        actions.append(action)
        next_states.append(next_state)
        rewards.append(reward)
    batched = base.reward(np.array(states), np.array(actions), np.array(next_states))
    assert batched.shape == (len(rewards),)
    np.testing.assert_allclose(batched, rewards, rtol=0, atol=1e-12)
    env.close()


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_restore_state_replays_exactly(env_id: str) -> None:
    env = gym.make(env_id)
    base: NAFMujocoEnv = env.unwrapped  # type: ignore[assignment]
    env.reset(seed=2)
    rng = np.random.default_rng(2)
    for _ in range(10):
        env.step(rng.uniform(env.action_space.low, env.action_space.high))
    saved = base.get_sim_state(mujoco.mjtState.mjSTATE_INTEGRATION)
    actions = rng.uniform(env.action_space.low, env.action_space.high, size=(20, env.action_space.shape[0]))
    first = [env.step(a)[:2] for a in actions]
    base.set_sim_state(saved, mujoco.mjtState.mjSTATE_INTEGRATION)
    second = [env.step(a)[:2] for a in actions]
    for (obs_a, rew_a), (obs_b, rew_b) in zip(first, second, strict=True):
        np.testing.assert_array_equal(obs_a, obs_b)
        assert rew_a == rew_b
    env.close()


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_bad_actions(env_id: str) -> None:
    env = gym.make(env_id)
    env.reset(seed=0)
    n = env.action_space.shape[0]
    with pytest.raises(ValueError, match="shape"):
        env.unwrapped.step(np.zeros(n + 1))
    bad = np.zeros(n)
    bad[0] = np.nan
    with pytest.raises(ValueError, match="Non-finite"):
        env.unwrapped.step(bad)
    # Out-of-bounds actions are clipped: the same transition as the clipped action.
    base: NAFMujocoEnv = env.unwrapped  # type: ignore[assignment]
    saved = base.get_sim_state(mujoco.mjtState.mjSTATE_INTEGRATION)
    big = 5.0 * env.action_space.high
    obs_big, rew_big, *_ = env.unwrapped.step(big)
    base.set_sim_state(saved, mujoco.mjtState.mjSTATE_INTEGRATION)
    obs_clip, rew_clip, *_ = env.unwrapped.step(env.action_space.high)
    np.testing.assert_array_equal(obs_big, obs_clip)
    assert rew_big == rew_clip
    env.close()


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_horizon_truncates(env_id: str) -> None:
    env = gym.make(env_id)
    env.reset(seed=0)
    horizon = ENV_SPECS[env_id][1]
    zero = np.zeros(env.action_space.shape)
    for t in range(horizon):
        _, _, terminated, truncated, _ = env.step(zero)
        assert not terminated
        assert truncated == (t == horizon - 1)
    env.close()


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_render_rgb_array(env_id: str) -> None:
    env = gym.make(env_id, render_mode="rgb_array", width=64, height=48)
    env.reset(seed=0)
    try:
        frame = env.render()
    except Exception as error:  # no GL backend on this machine (MUJOCO_GL=egl works on the CI machine)
        env.close()
        pytest.skip(f"no OpenGL backend for offscreen rendering: {error!r}")
    assert isinstance(frame, np.ndarray) and frame.shape == (48, 64, 3) and frame.dtype == np.uint8
    assert frame.std() > 0, "blank frame"
    env.close()


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_scripted_beats_random(env_id: str) -> None:
    """The task is solvable: the scripted controller's mean return over 3 episodes beats random actions' by a
    margin of 3 standard errors of the difference (the full comparison is benchmarks/domains.py)."""
    env = gym.make(env_id)
    controller = env.unwrapped.make_scripted_controller()
    returns: dict[str, list[float]] = {"random": [], "scripted": []}
    env.action_space.seed(0)
    for name in returns:
        for episode in range(3):
            obs, _ = env.reset(seed=100 + episode)
            controller.reset()
            total, done = 0.0, False
            while not done:
                action = env.action_space.sample() if name == "random" else controller(obs)
                obs, reward, terminated, truncated, _ = env.step(action)
                total += float(reward)
                done = terminated or truncated
            returns[name].append(total)
    scripted, random = np.array(returns["scripted"]), np.array(returns["random"])
    stderr = np.sqrt(scripted.var(ddof=1) / 3 + random.var(ddof=1) / 3)
    assert scripted.mean() - random.mean() > 3 * stderr, (scripted, random)
    assert scripted.mean() > random.mean()
    env.close()


def test_the_fixed_target_reacher_starts_near_one_configuration_with_one_target() -> None:
    env = gym.make("sb3_naf/Reacher3FixedTarget-v0")
    starts = np.stack([env.reset(seed=seed)[0] for seed in range(20)])
    np.testing.assert_allclose(starts[:, 9:11], np.tile([0.05, 0.2], (20, 1)))  # the target
    angles = np.arctan2(starts[:, 3:6], starts[:, 0:3])
    assert np.all(np.abs(angles) <= 0.1 + 1e-9) and np.std(angles) > 0.01  # 0 +- 0.1 rad
    np.testing.assert_array_equal(starts[:, 6:9], 0.0)  # at rest
    with pytest.raises(ValueError, match="reach"):
        gym.make("sb3_naf/Reacher3-v0", target=(0.5, 0.0)).reset()
