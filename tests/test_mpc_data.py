"""
The data MPC episodes write is the data the user's env produces: wrappers re-applied, actions stored in the units
they were taken in, n-step returns that stay inside their episode, and one seed for every random stream.
Each test guards against a corruption that is silent: nothing downstream raises an error (issue 10).
"""

from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from envs import EPISODE_TAG_ID
from gymnasium.envs.mujoco.reacher_v5 import ReacherEnv
from gymnasium.wrappers import RescaleAction, TimeAwareObservation, TimeLimit, TransformAction, TransformObservation
from stable_baselines3 import TD3
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import DummyVecEnv, VecFrameStack, VecNormalize

from sb3_naf import NAF, PrecisionOUNoise
from sb3_naf.callbacks import MPCEpisodeCallback, default_mpc_factory
from sb3_naf.control import MPCController
from sb3_naf.dynamics import MujocoModel

#: RescaleAction(-2, 2) bounds for Reacher-v5, float32 as its action space (float64 ones make gymnasium warn that it
#: lowers their precision)
LOW, HIGH = np.full(2, -2.0, np.float32), np.full(2, 2.0, np.float32)


class ConstantController:
    """A fixed action, in the units of the env it was made for."""

    def __init__(self, action: np.ndarray) -> None:
        self.action = np.asarray(action, dtype=np.float32)

    def reset(self) -> None:
        pass

    def predict(self, obs, state=None, episode_start=None, deterministic=True):
        return self.action.copy(), None


@pytest.fixture
def simulator_actions(monkeypatch: pytest.MonkeyPatch) -> dict[int, list[np.ndarray]]:
    """The actions every Reacher-v5 simulator receives, per unwrapped env (id), in call order."""
    received: dict[int, list[np.ndarray]] = {}
    step = ReacherEnv.step

    def recording_step(self: ReacherEnv, action: np.ndarray) -> Any:
        received.setdefault(id(self), []).append(np.array(action, dtype=np.float64))
        return step(self, action)

    monkeypatch.setattr(ReacherEnv, "step", recording_step)
    return received


def mpc_factory(planned: list[np.ndarray]):
    """True MPC (H = 3) on Reacher-v5, recording the first action of every plan (simulator units)."""

    class RecordingMPC(MPCController):
        def act(self, state: np.ndarray, index: int = 0, deterministic: bool = True) -> np.ndarray:
            action = super().act(state, index, deterministic)
            planned.append(action.copy())
            return action

    return lambda env: RecordingMPC(MujocoModel(env, fd_method="forward"), env, horizon=3)


def scaled_from_simulator(actions: np.ndarray) -> np.ndarray:
    """Reacher-v5's simulator bounds are [-1, 1]: its actions are their own scaled values."""
    return np.asarray(actions, dtype=np.float32)


# ----------------------------------------------------------------------------------------------------------------------
# Wrappers


def test_mpc_episodes_under_rescale_action_store_what_the_simulator_got(small_kwargs: dict, simulator_actions) -> None:
    """x < 1, training env in RescaleAction(-2, 2): the private env has the wrapper too, the controller's plan
    reaches the simulator unchanged, and the buffer holds it scaled in the training env's action space."""
    planned: list[np.ndarray] = []
    env = RescaleAction(gym.make("Reacher-v5"), LOW, HIGH)
    model = NAF("MlpPolicy", env, seed=0, **small_kwargs)
    callback = MPCEpisodeCallback(0.5, mpc_factory(planned))
    model.learn(50, callback=callback)
    assert callback.n_mpc_episodes == 1
    assert isinstance(callback.env, RescaleAction)
    got = np.array(simulator_actions[id(callback.env.unwrapped)])
    np.testing.assert_allclose(got, np.array(planned), atol=1e-6)  # MPC's action is the one applied
    rows = model.replay_buffer.actions[50:100, 0]
    np.testing.assert_allclose(rows, scaled_from_simulator(got), atol=1e-6)  # and the one stored


def test_mpc_one_under_rescale_action_with_two_envs(small_kwargs: dict, simulator_actions) -> None:
    """x = 1 with RescaleAction(-2, 2) on two envs: MPC's planned actions are the simulators' actions."""
    planned: list[np.ndarray] = []
    env = make_vec_env(
        "Reacher-v5", n_envs=2, seed=0, wrapper_class=RescaleAction, wrapper_kwargs={"min_action": LOW, "max_action": HIGH}
    )
    model = NAF("MlpPolicy", env, seed=0, **{**small_kwargs, "learning_starts": 5})
    model.learn(10, callback=MPCEpisodeCallback(1.0, mpc_factory(planned)))
    got = [np.array(simulator_actions[id(e.unwrapped)]) for e in env.envs]
    np.testing.assert_allclose(np.stack(got, axis=1).reshape(-1, 2), np.array(planned), atol=1e-6)
    np.testing.assert_allclose(model.replay_buffer.actions[:5], scaled_from_simulator(np.stack(got, axis=1)), atol=1e-6)


def test_mpc_episodes_keep_a_shorter_time_limit(small_kwargs: dict) -> None:
    env = TimeLimit(gym.make("Reacher-v5"), max_episode_steps=20)
    model = NAF("MlpPolicy", env, seed=0, **small_kwargs)
    callback = MPCEpisodeCallback(0.5, lambda env: ConstantController(np.zeros(2)))
    model.learn(40, callback=callback)
    assert callback.n_mpc_episodes == 2 and callback.n_mpc_timesteps == 40  # 20-step MPC episodes, not 50
    buffer = model.replay_buffer
    np.testing.assert_array_equal(np.flatnonzero(buffer.timeouts[:80, 0]), [19, 39, 59, 79])


@pytest.mark.parametrize("wrapper", ["transform", "time_aware"])
def test_mpc_episodes_keep_observation_wrappers(small_kwargs: dict, wrapper: str) -> None:
    base = gym.make("Reacher-v5")
    if wrapper == "transform":
        env: gym.Env = TransformObservation(base, lambda obs: obs + 100.0, base.observation_space)
    else:
        env = TimeAwareObservation(base)
    model = NAF("MlpPolicy", env, seed=0, **small_kwargs)
    callback = MPCEpisodeCallback(0.5, lambda env: ConstantController(np.zeros(2)))
    model.learn(50, callback=callback)
    mpc_obs = model.replay_buffer.observations[50:100, 0]
    mpc_next = model.replay_buffer.next_observations[50:100, 0]
    if wrapper == "transform":
        assert np.all(mpc_obs > 90.0) and np.all(mpc_next > 90.0)
    else:  # the last entry is the step count of the MPC episode
        np.testing.assert_array_equal(mpc_obs[:, -1], np.arange(50))
        np.testing.assert_array_equal(mpc_next[:, -1], np.arange(1, 51))


def test_mpc_episodes_under_vecnormalize_store_raw_data(small_kwargs: dict) -> None:
    env = VecNormalize(make_vec_env(EPISODE_TAG_ID, n_envs=1, seed=0))
    model = NAF("MlpPolicy", env, seed=0, **small_kwargs)
    callback = MPCEpisodeCallback(0.5, lambda env: ConstantController(np.array([0.5])))
    model.learn(60, callback=callback)
    n = model.replay_buffer.size()
    mpc = np.isclose(model.replay_buffer.actions[:n, 0, 0], 0.5)
    assert mpc.sum() == callback.n_mpc_timesteps > 0
    obs, rewards = model.replay_buffer.observations[:n, 0], model.replay_buffer.rewards[:n, 0]
    np.testing.assert_array_equal(rewards, obs[:, 1] + 1)  # raw: reward t + 1 after observation t, MPC rows too


class Unrecorded(gym.Wrapper):
    """A wrapper without recorded constructor arguments: gym.make cannot re-apply it."""


def test_unreproducible_envs_are_refused_or_built_by_env_factory(small_kwargs: dict) -> None:
    fixed = lambda env: ConstantController(np.zeros(2))  # noqa: E731
    model = NAF("MlpPolicy", Unrecorded(gym.make("Reacher-v5")), **small_kwargs)
    with pytest.raises(ValueError, match="env_factory"):
        model.learn(10, callback=MPCEpisodeCallback(0.5, fixed))
    callback = MPCEpisodeCallback(0.5, fixed, env_factory=lambda: Unrecorded(gym.make("Reacher-v5")))
    model.learn(50, callback=callback)
    assert isinstance(callback.env, Unrecorded) and callback.n_mpc_episodes == 1
    wrong = MPCEpisodeCallback(0.5, fixed, env_factory=lambda: RescaleAction(gym.make("Reacher-v5"), LOW, HIGH))
    with pytest.raises(ValueError, match="action_space"):
        model.learn(10, callback=wrong)
    stacked = VecFrameStack(DummyVecEnv([lambda: gym.make("Reacher-v5")]), n_stack=2)
    with pytest.raises(ValueError, match="VecFrameStack"):
        NAF("MlpPolicy", stacked, **small_kwargs).learn(10, callback=MPCEpisodeCallback(0.5, fixed))


def test_mpc_refuses_action_wrappers_it_cannot_invert() -> None:
    base = gym.make("Reacher-v5")
    env = TransformAction(base, lambda a: 0.5 * a, base.action_space)
    with pytest.raises(ValueError, match="TransformAction"):
        MPCController(MujocoModel(env), env, horizon=3)


# ----------------------------------------------------------------------------------------------------------------------
# n-step returns stay inside their episode


@pytest.mark.parametrize("train_freq", [1, 7, (1, "episode")])
@pytest.mark.parametrize("algo", ["naf", "td3"])
def test_nstep_returns_never_cross_an_episode_boundary(small_kwargs: dict, train_freq: Any, algo: str) -> None:
    """Every stored row's n-step sample (discount chain and next_obs) belongs to the row's own episode, for the
    algorithm's episodes and the MPC episodes alike (observations carry [episode id, t], reward t + 1)."""
    gamma = 0.9
    kwargs = {"learning_starts": 20, "batch_size": 8, "buffer_size": 5000, "gradient_steps": 1}
    kwargs.update(train_freq=train_freq, n_steps=3, gamma=gamma, seed=0)
    if algo == "naf":
        model: Any = NAF("MlpPolicy", EPISODE_TAG_ID, policy_kwargs={"net_arch": [16]}, **kwargs)
    else:
        model = TD3("MlpPolicy", EPISODE_TAG_ID, policy_kwargs={"net_arch": [16]}, **kwargs)
    callback = MPCEpisodeCallback(0.5, lambda env: ConstantController(np.array([0.5])))
    model.learn(300, callback=callback)
    buffer = model.replay_buffer
    n = buffer.size()
    assert callback.n_mpc_episodes >= 10 and n == model.num_timesteps + callback.n_mpc_timesteps
    for row in range(n - 1):  # the last row is the open end of the current episode
        sample = buffer._get_samples(np.array([row]))
        obs, next_obs = buffer.observations[row, 0], sample.next_observations.numpy()[0]
        assert next_obs[0] == obs[0], f"row {row}: next_obs from another episode"
        k = round(float(next_obs[1] - obs[1]))
        assert 1 <= k <= 3
        assert np.isclose(sample.discounts.item(), gamma**k), f"row {row}: discount of {k} steps"
        expected = sum(gamma**j * (obs[1] + 1 + j) for j in range(k))
        assert np.isclose(sample.rewards.item(), expected, rtol=1e-5), f"row {row}: rewards of another episode"


# ----------------------------------------------------------------------------------------------------------------------
# Seeds


def mpc_run(seed: int | None, mpc_fraction: float) -> NAF:
    noise = PrecisionOUNoise(2, sigma=0.2, precision_start=40)
    model = NAF(
        "MlpPolicy",
        "Reacher-v5",
        seed=seed,
        action_noise=noise,
        learning_starts=30,
        batch_size=16,
        gradient_steps=1,
        policy_kwargs={"net_arch": [16]},
    )
    factory = default_mpc_factory(horizon=3, noise_scale=0.05, fd_method="forward")  # seed=None: from the model's
    model.learn(100, callback=MPCEpisodeCallback(mpc_fraction, factory))
    return model


@pytest.mark.parametrize("mpc_fraction", [0.5, 1.0])
def test_same_seed_same_replay_buffer_with_mpc_noise(mpc_fraction: float) -> None:
    first, second, other = mpc_run(0, mpc_fraction), mpc_run(0, mpc_fraction), mpc_run(1, mpc_fraction)
    n = first.replay_buffer.size()
    assert n == second.replay_buffer.size() == (200 if mpc_fraction < 1 else 100)
    for name in ("observations", "next_observations", "actions", "rewards", "dones", "timeouts"):
        np.testing.assert_array_equal(getattr(first.replay_buffer, name)[:n], getattr(second.replay_buffer, name)[:n])
    assert not np.array_equal(first.replay_buffer.actions[:n], other.replay_buffer.actions[:n])


def test_a_user_seeded_precision_noise_keeps_its_stream(small_kwargs: dict) -> None:
    noise = PrecisionOUNoise(1, sigma=0.3, seed=3)
    model = NAF("MlpPolicy", "Pendulum-v1", action_noise=noise, **small_kwargs)  # no model seed
    model.learn(60)
    fresh = PrecisionOUNoise(1, sigma=0.3, seed=3)
    for _ in range(noise.n_calls):
        fresh()
    assert noise.n_calls == 60
    assert noise.rng.bit_generator.state == fresh.rng.bit_generator.state
    # several envs: the first keeps the user's stream, the others get their own
    vec_noise = PrecisionOUNoise(1, sigma=0.3, seed=3)
    model = NAF("MlpPolicy", make_vec_env("Pendulum-v1", n_envs=2), action_noise=vec_noise, **small_kwargs)
    model.learn(10)
    streams = [n.rng.bit_generator.state["state"]["state"] for n in model.action_noise.noises]
    assert streams[0] != streams[1]
    fresh = PrecisionOUNoise(1, sigma=0.3, seed=3)
    for _ in range(5):
        fresh()
    assert model.action_noise.noises[0].rng.bit_generator.state == fresh.rng.bit_generator.state
