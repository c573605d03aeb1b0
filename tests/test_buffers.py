"""FastReplaySampler must draw exactly what SB3's ReplayBuffer.sample draws under the same numpy seed."""

import numpy as np
import pytest
import torch as th
from envs import SpaceEnv
from gymnasium import spaces
from stable_baselines3.common.buffers import DictReplayBuffer, NStepReplayBuffer, ReplayBuffer
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

from sb3_naf import NAF
from sb3_naf.common.buffers import FastReplaySampler

OBS_SPACES = {
    "vector": spaces.Box(-5, 5, (3,), np.float32),
    "image": spaces.Box(0, 255, (2, 4, 3), np.uint8),
    "float64": spaces.Box(-5, 5, (2,), np.float64),
}


def fill(buffer: ReplayBuffer, n_transitions: int, seed: int = 0) -> None:
    """Random transitions with terminations and time-limit truncations."""
    rng = np.random.default_rng(seed)
    n_envs = buffer.n_envs
    for _ in range(n_transitions):
        obs = np.stack([buffer.observation_space.sample() for _ in range(n_envs)])
        next_obs = np.stack([buffer.observation_space.sample() for _ in range(n_envs)])
        action = rng.uniform(-1, 1, (n_envs, buffer.action_dim)).astype(np.float32)
        reward = rng.normal(size=n_envs).astype(np.float32)
        done = rng.random(n_envs) < 0.3
        truncated = done & (rng.random(n_envs) < 0.5)
        infos = [{"TimeLimit.truncated": bool(t)} for t in truncated]
        buffer.add(obs, next_obs, action, reward, done, infos)


def assert_same_samples(expected, actual) -> None:
    for name in ("observations", "actions", "next_observations", "dones", "rewards"):
        exp, act = getattr(expected, name), getattr(actual, name)
        assert act.shape == exp.shape, name
        assert act.dtype == exp.dtype, name
        assert act.device == exp.device, name
        assert th.equal(act, exp), name
    assert actual.discounts is None


@pytest.mark.parametrize("obs_key", list(OBS_SPACES))
@pytest.mark.parametrize("n_envs", [1, 2])
@pytest.mark.parametrize("optimize_memory_usage", [False, True])
@pytest.mark.parametrize("n_transitions", [7, 40])  # not full, full and wrapped around (buffer_size = 24 rows)
def test_same_samples_as_sb3(obs_key, n_envs, optimize_memory_usage, n_transitions):
    obs_space = OBS_SPACES[obs_key]
    obs_space.seed(0)
    buffer = ReplayBuffer(
        24 * n_envs,
        obs_space,
        spaces.Box(-1, 1, (2,), np.float32),
        device="cpu",
        n_envs=n_envs,
        optimize_memory_usage=optimize_memory_usage,
        # SB3 forbids both options together
        handle_timeout_termination=not optimize_memory_usage,
    )
    fill(buffer, n_transitions)
    if not optimize_memory_usage:
        assert buffer.timeouts.sum() > 0  # timeouts are exercised
    assert buffer.full == (n_transitions >= 24)
    sampler = FastReplaySampler("cpu")
    assert FastReplaySampler.supports(buffer, None)
    for seed in range(3):
        np.random.seed(seed)
        expected = buffer.sample(64)
        next_draw_sb3 = np.random.randint(1 << 30)
        np.random.seed(seed)
        actual = sampler.sample(buffer, 64)
        next_draw_fast = np.random.randint(1 << 30)
        assert_same_samples(expected, actual)
        # Same random draws: the global numpy stream continues identically
        assert next_draw_fast == next_draw_sb3


def test_sampler_sees_new_rows_and_replaced_arrays():
    obs_space = OBS_SPACES["vector"]
    buffer = ReplayBuffer(50, obs_space, spaces.Box(-1, 1, (1,), np.float32), device="cpu")
    sampler = FastReplaySampler("cpu")
    fill(buffer, 5, seed=1)
    sampler.sample(buffer, 8)
    # Rows added after the first call are sampled (zero-copy views of the same memory)
    fill(buffer, 20, seed=2)
    np.random.seed(3)
    expected = buffer.sample(32)
    np.random.seed(3)
    assert_same_samples(expected, sampler.sample(buffer, 32))
    # Arrays replaced (as load_replay_buffer does) are picked up
    buffer.observations = buffer.observations + 1.0
    buffer.rewards = -buffer.rewards
    np.random.seed(4)
    expected = buffer.sample(32)
    np.random.seed(4)
    assert_same_samples(expected, sampler.sample(buffer, 32))
    # A different buffer object too
    other = ReplayBuffer(50, obs_space, spaces.Box(-1, 1, (1,), np.float32), device="cpu")
    fill(other, 10, seed=5)
    np.random.seed(6)
    expected = other.sample(16)
    np.random.seed(6)
    assert_same_samples(expected, sampler.sample(other, 16))


def test_supports():
    obs_space = OBS_SPACES["vector"]
    action_space = spaces.Box(-1, 1, (1,), np.float32)
    plain = ReplayBuffer(10, obs_space, action_space, device="cpu")
    assert FastReplaySampler.supports(plain, None)
    vec_normalize = VecNormalize(DummyVecEnv([lambda: SpaceEnv(obs_space, action_space)]))
    assert not FastReplaySampler.supports(plain, vec_normalize)
    assert not FastReplaySampler.supports(NStepReplayBuffer(10, obs_space, action_space, device="cpu"), None)
    dict_space = spaces.Dict({"a": obs_space})
    assert not FastReplaySampler.supports(DictReplayBuffer(10, dict_space, action_space, device="cpu"), None)


def test_naf_training_identical_with_sb3_sampler(monkeypatch):
    """Training with the fast sampler gives the same network as training through ReplayBuffer.sample."""

    def train(use_fast: bool):
        if not use_fast:
            monkeypatch.setattr(FastReplaySampler, "supports", staticmethod(lambda buffer, env: False))
        model = NAF(
            "MlpPolicy",
            SpaceEnv(),
            learning_starts=30,
            batch_size=16,
            gradient_steps=2,
            policy_kwargs={"net_arch": [16]},
            seed=3,
        )
        calls = []
        original = FastReplaySampler.sample
        monkeypatch.setattr(FastReplaySampler, "sample", lambda self, *a, **k: (calls.append(1), original(self, *a, **k))[1])
        model.learn(80)
        monkeypatch.undo()
        return model, len(calls)

    fast_model, fast_calls = train(True)
    sb3_model, sb3_calls = train(False)
    assert fast_calls == fast_model._n_updates > 0
    assert sb3_calls == 0
    for (name, p_fast), p_sb3 in zip(
        fast_model.policy.state_dict().items(), sb3_model.policy.state_dict().values(), strict=True
    ):
        assert th.equal(p_fast, p_sb3), name
