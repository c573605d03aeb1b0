"""Clear errors for what NAF cannot do, and loud failures instead of silent NaN training."""

import zipfile

import numpy as np
import pytest
import torch as th
from envs import NaNRewardWrapper, SpaceEnv
from gymnasium import spaces
from stable_baselines3 import TD3

from sb3_naf import NAF, MlpPolicy
from sb3_naf.naf.naf import NonFiniteLossError

BOX_OBS = spaces.Box(-1, 1, (3,), np.float32)
DICT_OBS = spaces.Dict({"position": spaces.Box(-1, 1, (2,), np.float32), "velocity": spaces.Box(-1, 1, (2,), np.float32)})


@pytest.mark.parametrize(
    "action_space",
    [spaces.Discrete(3), spaces.MultiDiscrete([2, 3]), spaces.MultiBinary(4)],
    ids=["Discrete", "MultiDiscrete", "MultiBinary"],
)
def test_non_box_action_space(action_space):
    with pytest.raises(ValueError, match=r"continuous.*Box"):
        NAF("MlpPolicy", SpaceEnv(BOX_OBS, action_space))


@pytest.mark.parametrize(
    "low, high",
    [
        (-np.inf, np.inf),
        (np.array([-1.0, -np.inf], np.float32), np.array([1.0, 1.0], np.float32)),
        (np.array([-1.0, -1.0], np.float32), np.array([1.0, np.inf], np.float32)),
    ],
)
def test_infinite_action_bounds(low, high):
    action_space = spaces.Box(low, high, (2,), np.float32)
    with pytest.raises(ValueError, match="finite"):
        NAF("MlpPolicy", SpaceEnv(BOX_OBS, action_space))


def test_dict_observation_with_mlp_policy_name():
    # SB3's own check
    with pytest.raises(ValueError, match="MultiInputPolicy"):
        NAF("MlpPolicy", SpaceEnv(DICT_OBS))


def test_dict_observation_with_mlp_policy_class():
    # The class object slips past SB3's check: NAF's own
    with pytest.raises(ValueError, match="MultiInputPolicy"):
        NAF(MlpPolicy, SpaceEnv(DICT_OBS))


def test_dict_observation_with_multi_input_policy_works():
    model = NAF("MultiInputPolicy", SpaceEnv(DICT_OBS), learning_starts=10, batch_size=8, policy_kwargs={"net_arch": [8]})
    model.learn(20)
    assert model._n_updates > 0


def test_unknown_policy_name():
    with pytest.raises(ValueError, match="Policy NotAPolicy unknown"):
        NAF("NotAPolicy", SpaceEnv())


def test_missing_model_file(tmp_path):
    path = tmp_path / "does_not_exist"
    # SB3 >= 2 raises FileNotFoundError (SB3 1.x: ValueError "could not be found"); both name the path
    with pytest.raises((ValueError, FileNotFoundError), match=r"could not be found|No such file") as info:
        NAF.load(path)
    assert "does_not_exist" in str(info.value)


@pytest.mark.parametrize("content", ["garbage", "truncated"])
def test_corrupted_model_file(tmp_path, content):
    path = tmp_path / "model.zip"
    if content == "garbage":
        path.write_bytes(b"\x00\x01 this is not a zip file " * 20)
    else:
        model = NAF("MlpPolicy", SpaceEnv(), policy_kwargs={"net_arch": [8]})
        model.save(path)
        data = path.read_bytes()
        assert zipfile.is_zipfile(path)
        path.write_bytes(data[: len(data) // 2])
    with pytest.raises(ValueError, match="zip"):
        NAF.load(path)


def test_model_of_another_algorithm(tmp_path):
    path = tmp_path / "td3.zip"
    TD3("MlpPolicy", SpaceEnv(), policy_kwargs={"net_arch": [8]}).save(path)
    with pytest.raises(ValueError, match="NAFPolicy"):
        NAF.load(path)


def test_invalid_hyperparameters():
    env = SpaceEnv()
    with pytest.raises(ValueError, match="loss"):
        NAF("MlpPolicy", env, loss="l1")
    with pytest.raises(ValueError, match="tau"):
        NAF("MlpPolicy", env, tau=1.5)
    with pytest.raises(ValueError, match="max_grad_norm"):
        NAF("MlpPolicy", env, max_grad_norm=0.0)
    with pytest.raises(ValueError, match="mu_penalty_coef"):
        NAF("MlpPolicy", env, mu_penalty_coef=-1.0)
    with pytest.raises(ValueError, match="log_diag_bounds"):
        NAF("MlpPolicy", env, policy_kwargs={"log_diag_bounds": (2.0, -2.0)})


@pytest.mark.parametrize(
    "net_arch",
    [
        {"v": [8], "mu": [8]},
        {"v": [8], "mu": [8], "l": [8], "q": [8]},
        {"pi": [8], "qf": [8]},
        {"value": [8], "mu": [8], "l": [8]},
    ],
)
def test_invalid_net_arch_dict(net_arch):
    with pytest.raises(ValueError, match=r"net_arch.*'v', 'mu', 'l'"):
        NAF("MlpPolicy", SpaceEnv(), policy_kwargs={"net_arch": net_arch})


def test_invalid_net_arch_type():
    with pytest.raises(ValueError, match="net_arch"):
        NAF("MlpPolicy", SpaceEnv(), policy_kwargs={"net_arch": 32})


SMALL = {"learning_starts": 20, "batch_size": 16, "gradient_steps": 1, "policy_kwargs": {"net_arch": [16]}}


@pytest.mark.parametrize("bad_value", [float("nan"), float("inf"), 1e38])
def test_non_finite_reward_raises(bad_value):
    # 1e38 is finite in float32 but its square (the MSE) is not
    env = NaNRewardWrapper(SpaceEnv(), after=5, bad_value=bad_value)
    model = NAF("MlpPolicy", env, **SMALL)
    with pytest.raises(NonFiniteLossError, match=r"(?s)learning rate.*unscaled rewards or observations") as info:
        model.learn(100)
    assert isinstance(info.value, FloatingPointError)
    message = str(info.value)
    assert "VecNormalize" in message and "max_grad_norm" in message
    if not np.isfinite(bad_value):
        assert "Bellman target" in message


def test_non_finite_buffer_raises_before_update():
    model = NAF("MlpPolicy", SpaceEnv(), **SMALL)
    model.learn(40)
    assert model._n_updates > 0
    before = [p.detach().clone() for p in model.policy.parameters()]
    model.replay_buffer.rewards[: model.replay_buffer.pos] = np.nan
    with pytest.raises(NonFiniteLossError, match="Bellman target"):
        model.train(gradient_steps=1, batch_size=16)
    # The optimizer never applied the NaN update
    assert all(th.equal(p, q) for p, q in zip(model.policy.parameters(), before, strict=True))
    assert all(th.isfinite(p).all() for p in model.policy.parameters())


def test_non_finite_q_raises():
    # Infinite stored actions: the target is finite, Q is not
    model = NAF("MlpPolicy", SpaceEnv(), **SMALL)
    model.learn(40)
    model.replay_buffer.actions[: model.replay_buffer.pos] = np.inf
    with pytest.raises(NonFiniteLossError, match="non-finite values in Q"):
        model.train(gradient_steps=1, batch_size=16)


def test_non_finite_observation_raises():
    model = NAF("MlpPolicy", SpaceEnv(), **SMALL)
    model.learn(40)
    model.replay_buffer.next_observations[: model.replay_buffer.pos] = np.nan
    with pytest.raises(NonFiniteLossError, match="observations"):
        model.train(gradient_steps=1, batch_size=16)
