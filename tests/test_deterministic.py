"""Same seed, same run (style of SB3's tests/test_deterministic.py)."""

import numpy as np
import pytest
import torch as th
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.noise import NormalActionNoise

from sb3_naf import NAF

N_STEPS_TRAINING = 150


def train(seed: int, n_envs: int, small_kwargs: dict, **kwargs) -> tuple[NAF, np.ndarray]:
    env = make_vec_env("Pendulum-v1", n_envs=n_envs, env_kwargs={"max_episode_steps": 50})
    model = NAF(
        "MlpPolicy",
        env,
        action_noise=NormalActionNoise(np.zeros(1), 0.1 * np.ones(1)),
        seed=seed,
        **small_kwargs,
        **kwargs,
    )
    model.learn(N_STEPS_TRAINING)
    env.seed(0)  # same evaluation states for every run
    obs = env.reset()
    actions = []
    for _ in range(20):
        action, _ = model.predict(obs, deterministic=True)
        obs, _, _, _ = env.step(action)
        actions.append(action)
    return model, np.stack(actions)


@pytest.mark.parametrize("n_envs", [1, 2])
@pytest.mark.parametrize("extra", [{}, {"policy_kwargs": {"net_arch": [32, 32], "batch_norm": True}}, {"n_steps": 3}])
def test_deterministic_training(small_kwargs, n_envs, extra):
    small_kwargs.update(extra)
    results = [train(seed, n_envs, small_kwargs) for seed in (3, 3, 4)]
    (model_a, actions_a), (model_b, actions_b), (model_c, actions_c) = results
    assert model_a._n_updates > 0
    # Same seed: identical parameters, replay buffer and actions
    state_a, state_b, state_c = (m.policy.state_dict() for m in (model_a, model_b, model_c))
    for key in state_a:
        assert th.equal(state_a[key], state_b[key]), key
    np.testing.assert_array_equal(model_a.replay_buffer.actions, model_b.replay_buffer.actions)
    np.testing.assert_array_equal(model_a.replay_buffer.observations, model_b.replay_buffer.observations)
    np.testing.assert_array_equal(actions_a, actions_b)
    # Another seed: a different run
    assert any(not th.equal(state_a[key], state_c[key]) for key in state_a)
    assert not np.array_equal(model_a.replay_buffer.actions, model_c.replay_buffer.actions)
    assert not np.array_equal(actions_a, actions_c)
