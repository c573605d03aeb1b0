"""
Box action spaces of any shape: NAF works on the flattened action (``n`` = the number of entries, SB3's
``get_action_dim``), its replay buffer stores flat scaled actions (as SB3's does), and everything facing the env
(``predict``, the exploratory action) has the env's shape. A (2, 2) space gets a 4-dim mu (not
``action_space.shape[0]`` = 2), and ``learn`` runs past the first policy action.
"""

from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3.common.env_checker import check_env
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.noise import NormalActionNoise

from sb3_naf import NAF
from sb3_naf.common.noise import PrecisionOUNoise

SPACES = {
    "2x2": spaces.Box(-1.0, 1.0, (2, 2), np.float32),
    # different bounds per entry, so that a scaling bug or an entry permutation shows
    "2x2-bounds": spaces.Box(np.array([[-2.0, 0.0], [-1.0, 1.0]], np.float32), np.array([[2.0, 1.0], [3.0, 5.0]], np.float32)),
    "1x2x2": spaces.Box(-0.5, 0.5, (1, 2, 2), np.float32),
    "3": spaces.Box(np.array([-2.0, 0.0, -1.0], np.float32), np.array([2.0, 1.0, 3.0], np.float32)),
}


class RecordingEnv(gym.Env):
    """
    A ``check_env``-valid env with a given Box action space: 3-D observations that depend on the actions (so Q has
    something to learn), reward ``-|a|^2`` of the flattened action, 20-step episodes; every action it receives is
    kept in ``taken``.
    """

    observation_space = spaces.Box(-10.0, 10.0, (3,), np.float32)

    def __init__(self, action_space: spaces.Box) -> None:
        super().__init__()
        self.action_space = action_space
        self.taken: list[np.ndarray] = []
        self._obs = np.zeros(3, np.float32)
        self._t = 0

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        self._obs = self.np_random.uniform(-1, 1, 3).astype(np.float32)
        self._t = 0
        return self._obs.copy(), {}

    def step(self, action):
        action = np.asarray(action)
        assert action.shape == self.action_space.shape, action.shape
        self.taken.append(action.copy())
        flat = action.reshape(-1).astype(np.float64)
        self._obs = np.clip(0.9 * self._obs + 0.1 * flat[:3].sum(), -10, 10).astype(np.float32)
        self._t += 1
        return self._obs.copy(), -float(np.sum(flat**2)), False, self._t >= 20, {}


def small_naf(env: Any, **kwargs: Any) -> NAF:
    settings: dict[str, Any] = {
        "learning_starts": 50,
        "batch_size": 16,
        "gradient_steps": 1,
        "buffer_size": 1000,
        "policy_kwargs": {"net_arch": [16]},
        "seed": 0,
    }
    settings.update(kwargs)
    return NAF("MlpPolicy", env, **settings)


@pytest.mark.parametrize("name", list(SPACES))
def test_learn_predict_and_buffer_on_box_shapes(name: str) -> None:
    space = SPACES[name]
    env = RecordingEnv(space)
    check_env(env, warn=False)
    env.taken.clear()
    model = small_naf(env)
    n = int(np.prod(space.shape))
    assert model.policy.naf_net.action_dim == n
    model.learn(200)
    # the buffer holds every action the env got, scaled to [-1, 1] and flat (past learning_starts: mu's actions)
    stored = model.replay_buffer.actions[: model.replay_buffer.pos, 0]
    assert stored.shape == (200, n)
    taken = np.array(env.taken[-200:])
    np.testing.assert_allclose(stored, model.policy.scale_action(taken).reshape(200, n), atol=1e-5)
    # predict: the env's shape, within the bounds, for one observation and for a batch
    obs, _ = env.reset(seed=1)
    action, _ = model.predict(obs, deterministic=True)
    assert action.shape == space.shape and space.contains(action.astype(np.float32))
    actions, _ = model.predict(np.stack([obs, -obs]), deterministic=True)
    assert actions.shape == (2, *space.shape)
    np.testing.assert_allclose(actions[0], action, rtol=1e-5, atol=1e-6)  # batched matmuls round differently
    # Q at mu is V (argmax), lower elsewhere; q_value takes flat scaled actions and env-shaped ones alike
    obs_t, _ = model.policy.obs_to_tensor(np.stack([obs, -obs]))
    with th.no_grad():
        mu = model.policy.naf_net.mu(obs_t)
        assert mu.shape == (2, n)
        value = model.policy.value(obs_t)
        np.testing.assert_allclose(model.policy.q_value(obs_t, mu).numpy(), value.numpy(), rtol=1e-6, atol=1e-6)
        other = th.clamp(mu + 0.3, -1, 1) * -1
        q_flat = model.policy.q_value(obs_t, other)
        q_shaped = model.policy.q_value(obs_t, other.reshape(2, *space.shape))
    assert q_flat.shape == (2, 1)
    np.testing.assert_allclose(q_shaped.numpy(), q_flat.numpy())
    assert bool((q_flat <= value).all())


@pytest.mark.parametrize("name", ["2x2-bounds", "3"])
def test_multiple_envs_and_action_noise_on_box_shapes(name: str) -> None:
    """Two envs; Gaussian noise of the env's shape, of the flat shape, a one-entry one and one of rl-zoo's shape
    (``action_space.shape[0]`` entries, broadcast as in SB3), and NAF-P's (which is flat: n x n precisions)."""
    space = SPACES[name]
    n = int(np.prod(space.shape))
    for noise in (
        NormalActionNoise(np.zeros(space.shape), 0.2 * np.ones(space.shape)),
        NormalActionNoise(np.zeros(n), 0.2 * np.ones(n)),
        NormalActionNoise(np.zeros(1), 0.2 * np.ones(1)),
        NormalActionNoise(np.zeros(space.shape[0]), 0.2 * np.ones(space.shape[0])),
        PrecisionOUNoise(n, sigma=0.2),
    ):
        venv = make_vec_env(lambda: RecordingEnv(space), n_envs=2, seed=0)
        model = small_naf(venv, action_noise=noise)
        model.learn(120)
        envs = [e.unwrapped for e in venv.envs]  # type: ignore[attr-defined]
        stored = model.replay_buffer.actions[: model.replay_buffer.pos]
        for i, env in enumerate(envs):
            taken = np.array(env.taken[-len(stored) :])
            np.testing.assert_allclose(stored[:, i], model.policy.scale_action(taken).reshape(len(stored), n), atol=1e-5)
        assert np.all(np.abs(stored) <= 1.0)


def test_save_load_round_trip_on_a_2x2_space(tmp_path) -> None:
    space = SPACES["2x2-bounds"]
    env = RecordingEnv(space)
    model = small_naf(env)
    model.learn(100)
    obs = np.stack([env.observation_space.sample() for _ in range(5)])
    before, _ = model.predict(obs, deterministic=True)
    model.save(tmp_path / "naf_2x2")
    loaded = NAF.load(tmp_path / "naf_2x2", env=env)
    after, _ = loaded.predict(obs, deterministic=True)
    assert after.shape == (5, 2, 2)
    np.testing.assert_array_equal(after, before)
    assert loaded.action_space == space
    loaded.learn(100, reset_num_timesteps=False)  # keeps learning on the same space


def test_action_noise_of_the_wrong_size_is_refused_clearly() -> None:
    space = SPACES["2x2"]
    model = small_naf(RecordingEnv(space), action_noise=NormalActionNoise(np.zeros(3), 0.1 * np.ones(3)))
    with pytest.raises(ValueError, match=r"action_noise\(\) returned shape \(3,\).*needs 4 entries"):
        model.learn(10)
