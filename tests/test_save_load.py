"""Saving and loading NAF models, policies and replay buffers (style of SB3's tests/test_save_load.py)."""

import io

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3.common import base_class
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.noise import NormalActionNoise, VectorizedActionNoise

from sb3_naf import NAF, NAFPolicy

POLICY_KWARGS = {
    "shared": {"net_arch": [32, 32]},
    "towers": {"net_arch": {"v": [16], "mu": [16], "l": [16]}},
    "batch_norm": {"net_arch": [32, 32], "batch_norm": True},
}


def make_env(n_envs: int = 1, seed: int = 0):
    return make_vec_env("Pendulum-v1", n_envs=n_envs, seed=seed, env_kwargs={"max_episode_steps": 50})


def assert_state_dicts_equal(first: dict, second: dict) -> None:
    assert first.keys() == second.keys()
    for key in first:
        assert th.equal(first[key], second[key]), key


def assert_optimizer_states_equal(first: th.optim.Optimizer, second: th.optim.Optimizer) -> None:
    state1, state2 = first.state_dict(), second.state_dict()
    assert state1["param_groups"] == state2["param_groups"]
    assert state1["state"].keys() == state2["state"].keys()
    assert len(state1["state"]) > 0
    for key in state1["state"]:
        for name, value in state1["state"][key].items():
            assert th.equal(value, state2["state"][key][name]), (key, name)


@pytest.fixture
def observations():
    space = gym.make("Pendulum-v1").observation_space
    space.seed(0)
    return np.stack([space.sample() for _ in range(16)])


@pytest.mark.parametrize("policy_key", list(POLICY_KWARGS))
def test_save_load(tmp_path, small_kwargs, observations, policy_key):
    small_kwargs["policy_kwargs"] = POLICY_KWARGS[policy_key]
    env = make_env()
    model = NAF("MlpPolicy", env, action_noise=NormalActionNoise(np.zeros(1), 0.1 * np.ones(1)), seed=0, **small_kwargs)
    model.learn(total_timesteps=100)
    n_updates = model._n_updates
    assert n_updates > 0
    actions, _ = model.predict(observations, deterministic=True)
    q_values = model.policy.q_value(th.as_tensor(observations), th.zeros(16, 1)).detach()

    model.save(tmp_path / "naf")
    loaded = NAF.load(tmp_path / "naf", env=env)

    assert_state_dicts_equal(model.policy.state_dict(), loaded.policy.state_dict())
    assert_optimizer_states_equal(model.policy.optimizer, loaded.policy.optimizer)
    new_actions, _ = loaded.predict(observations, deterministic=True)
    np.testing.assert_array_equal(actions, new_actions)
    assert th.equal(loaded.policy.q_value(th.as_tensor(observations), th.zeros(16, 1)).detach(), q_values)
    for attr in (
        "gamma",
        "tau",
        "batch_size",
        "learning_starts",
        "loss",
        "mu_penalty_coef",
        "mu_penalty_threshold",
        "_n_updates",
    ):
        assert getattr(loaded, attr) == getattr(model, attr), attr
    # The aliases point into the loaded policy, not at stale networks
    assert loaded.naf_net is loaded.policy.naf_net
    assert loaded.naf_net_target is loaded.policy.naf_net_target
    assert all(p is q for p, q in zip(loaded._params, loaded.policy.naf_net.parameters(), strict=True))
    assert all(p is q for p, q in zip(loaded._target_params, loaded.policy.naf_net_target.parameters(), strict=True))

    # Training resumes: updates continue counting and change the loaded network (not a stale copy)
    before = {k: v.clone() for k, v in loaded.policy.naf_net.state_dict().items()}
    loaded.learn(total_timesteps=50, reset_num_timesteps=False)
    assert loaded.num_timesteps == 150
    assert loaded._n_updates == n_updates + 50
    assert any(not th.equal(before[k], v) for k, v in loaded.policy.naf_net.state_dict().items())
    changed, _ = loaded.predict(observations, deterministic=True)
    assert not np.array_equal(changed, actions)


def test_save_load_replay_buffer(tmp_path, small_kwargs):
    model = NAF("MlpPolicy", make_env(), seed=0, **small_kwargs)
    model.learn(total_timesteps=120)
    path = tmp_path / "replay_buffer.pkl"
    model.save_replay_buffer(path)
    assert path.is_file()
    old_buffer = model.replay_buffer

    small_kwargs["learning_starts"] = 0
    new_model = NAF("MlpPolicy", make_env(), seed=1, **small_kwargs)
    new_model.load_replay_buffer(path)
    buffer = new_model.replay_buffer
    assert buffer is not old_buffer
    assert buffer.size() == old_buffer.size() == 120
    assert buffer.pos == old_buffer.pos and buffer.full == old_buffer.full
    for name in ("observations", "next_observations", "actions", "rewards", "dones", "timeouts"):
        np.testing.assert_array_equal(getattr(buffer, name), getattr(old_buffer, name), err_msg=name)
    # The loaded buffer is the one trained on and extended
    new_model.learn(total_timesteps=10, reset_num_timesteps=False)
    assert new_model.replay_buffer is buffer
    assert buffer.size() == 130
    assert new_model._n_updates == 10


@pytest.mark.parametrize("n_envs_load", [1, 3])
def test_load_with_different_n_envs(tmp_path, small_kwargs, n_envs_load):
    model = NAF(
        "MlpPolicy", make_env(2), action_noise=NormalActionNoise(np.zeros(1), 0.1 * np.ones(1)), seed=0, **small_kwargs
    )
    model.learn(total_timesteps=100)
    assert isinstance(model.action_noise, VectorizedActionNoise) and model.action_noise.n_envs == 2
    model.save(tmp_path / "naf")

    env = make_env(n_envs_load, seed=1)
    loaded = NAF.load(tmp_path / "naf", env=env)
    assert loaded.n_envs == n_envs_load
    loaded.learn(total_timesteps=60)
    assert loaded.num_timesteps >= 60
    assert isinstance(loaded.action_noise, VectorizedActionNoise)
    assert loaded.action_noise.n_envs == n_envs_load
    assert loaded.action_noise().shape == (n_envs_load, 1)


def test_load_custom_objects(tmp_path, small_kwargs):
    model = NAF("MlpPolicy", make_env(), learning_rate=1e-3, gamma=0.99, seed=0, **small_kwargs)
    model.learn(total_timesteps=60)
    model.save(tmp_path / "naf")
    loaded = NAF.load(tmp_path / "naf", env=make_env(), custom_objects={"learning_rate": 5e-4, "gamma": 0.5})
    assert loaded.gamma == 0.5
    loaded.learn(total_timesteps=60, reset_num_timesteps=False)
    assert all(group["lr"] == 5e-4 for group in loaded.policy.optimizer.param_groups)


def test_load_on_cpu(tmp_path, small_kwargs, observations):
    model = NAF("MlpPolicy", make_env(), seed=0, **small_kwargs)
    model.learn(total_timesteps=60)
    model.save(tmp_path / "naf")
    loaded = NAF.load(tmp_path / "naf", device="cpu")
    assert loaded.device.type == "cpu"
    assert all(p.device.type == "cpu" for p in loaded.policy.parameters())
    assert all(b.device.type == "cpu" for b in loaded.policy.buffers())
    np.testing.assert_array_equal(model.predict(observations)[0], loaded.predict(observations)[0])
    # Loaded without an env: set one and train
    assert loaded.get_env() is None
    loaded.set_env(make_env())
    loaded.learn(total_timesteps=60, reset_num_timesteps=False)
    assert loaded._n_updates > model._n_updates


@pytest.mark.parametrize("policy_key", ["shared", "batch_norm"])
def test_save_load_policy(tmp_path, small_kwargs, observations, policy_key):
    small_kwargs["policy_kwargs"] = POLICY_KWARGS[policy_key]
    model = NAF("MlpPolicy", make_env(), seed=0, **small_kwargs)
    model.learn(total_timesteps=100)
    actions, _ = model.predict(observations, deterministic=True)
    model.policy.save(tmp_path / "policy.pkl")
    policy = NAFPolicy.load(tmp_path / "policy.pkl")
    assert_state_dicts_equal(model.policy.state_dict(), policy.state_dict())
    new_actions, _ = policy.predict(observations, deterministic=True)
    np.testing.assert_array_equal(actions, new_actions)
    # Tensor methods of the loaded policy
    obs = th.as_tensor(observations)
    assert th.equal(policy.value(obs), model.policy.value(obs))
    assert th.equal(policy.precision(obs), model.policy.precision(obs))


def test_save_to_file_object_and_path_variants(tmp_path, small_kwargs, observations):
    model = NAF("MlpPolicy", make_env(), seed=0, **small_kwargs)
    model.learn(total_timesteps=60)
    expected, _ = model.predict(observations, deterministic=True)
    # A file-like object
    buffer = io.BytesIO()
    model.save(buffer)
    buffer.seek(0)
    np.testing.assert_array_equal(NAF.load(buffer).predict(observations, deterministic=True)[0], expected)
    # No suffix: ".zip" is appended; a missing parent folder is created
    with pytest.warns(UserWarning, match="new_folder' does not exist. Will create it."):
        model.save(tmp_path / "new_folder" / "model")
    assert (tmp_path / "new_folder" / "model.zip").is_file()
    np.testing.assert_array_equal(NAF.load(tmp_path / "new_folder" / "model").predict(observations)[0], expected)
    # A str path
    model.save(str(tmp_path / "model_str.zip"))
    assert (tmp_path / "model_str.zip").is_file()


def test_failed_save_keeps_existing_file(tmp_path, small_kwargs, observations, monkeypatch):
    model = NAF("MlpPolicy", make_env(), seed=0, **small_kwargs)
    model.learn(total_timesteps=60)
    path = tmp_path / "model.zip"
    model.save(path)
    content = path.read_bytes()

    def failing_save(save_path, *args, **kwargs):
        save_path.write(b"partial archive")  # half-written, then the failure
        raise OSError("disk full")

    monkeypatch.setattr(base_class, "save_to_zip_file", failing_save)
    model.learn(total_timesteps=10, reset_num_timesteps=False)
    with pytest.raises(OSError, match="disk full"):
        model.save(path)
    monkeypatch.undo()
    assert path.read_bytes() == content
    assert sorted(p.name for p in tmp_path.iterdir()) == ["model.zip"]  # no temporary file left behind
    NAF.load(path).predict(observations)


@pytest.mark.parametrize(
    "kind, expected",
    [
        ("empty", "it is empty"),
        ("truncated", "truncated"),
        ("replay_buffer", "model.load_replay_buffer"),
        ("text", "not a model file saved by SB3"),
    ],
)
def test_load_of_a_file_that_is_not_a_model_says_what_it_is(tmp_path, small_kwargs, kind, expected):
    model = NAF("MlpPolicy", make_env(), seed=0, **small_kwargs)
    model.learn(total_timesteps=60)
    good = tmp_path / "model.zip"
    model.save(good)
    path = tmp_path / "bad.zip"
    if kind == "empty":
        path.write_bytes(b"")
    elif kind == "truncated":
        path.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    elif kind == "replay_buffer":
        model.save_replay_buffer(path)  # a pickle, whatever its name
    else:
        path.write_text("<html>404 Not Found</html>")
    with pytest.raises(ValueError, match=expected) as info:
        NAF.load(path)
    assert str(path) in str(info.value) and "NAF.load" in str(info.value)
    with pytest.raises(ValueError, match=expected):  # the ".zip" left out, as SB3 allows
        NAF.load(tmp_path / "bad")
    NAF.load(good)  # a good archive still loads


def test_load_of_a_missing_file_keeps_sb3s_error(tmp_path):
    with pytest.raises(FileNotFoundError):
        NAF.load(tmp_path / "missing.zip")
