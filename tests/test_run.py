"""NAF runs end to end with SB3's features (style of SB3's tests/test_run.py): short runs, small networks."""

import csv
import os

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3 import HerReplayBuffer
from stable_baselines3.common.buffers import NStepReplayBuffer, ReplayBuffer
from stable_baselines3.common.callbacks import CheckpointCallback, EvalCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.envs import BitFlippingEnv, FakeImageEnv
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.logger import configure
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.noise import NormalActionNoise, OrnsteinUhlenbeckActionNoise
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from stable_baselines3.common.vec_env import VecNormalize

from sb3_naf import NAF, CnnPolicy, MlpPolicy, MultiInputPolicy, NAFPolicy, __version__
from sb3_naf.naf.policies import NAFNetwork

LOGGED_KEYS = [
    "train/loss",
    "train/n_updates",
    "train/learning_rate",
    "naf/value_mean",
    "naf/log_det_precision",
    "naf/mu_saturation",
    "naf/q_loss",
    "naf/mu_penalty",
    "naf/advantage_mean",
]


class ActionRecorder(gym.Wrapper):
    """Keeps every action the env receives."""

    def __init__(self, env):
        super().__init__(env)
        self.actions = []

    def step(self, action):
        self.actions.append(np.array(action, copy=True))
        return self.env.step(action)


def test_public_api():
    import sb3_naf

    assert set(sb3_naf.__all__) == {
        "NAF",
        "NAFPolicy",
        "MlpPolicy",
        "CnnPolicy",
        "MultiInputPolicy",
        "PrecisionOUNoise",
        "__version__",
    }
    assert isinstance(__version__, str) and __version__[0].isdigit()
    assert issubclass(CnnPolicy, NAFPolicy) and issubclass(MultiInputPolicy, NAFPolicy) and MlpPolicy is NAFPolicy
    assert NAF.policy_aliases == {"MlpPolicy": MlpPolicy, "CnnPolicy": CnnPolicy, "MultiInputPolicy": MultiInputPolicy}


@pytest.mark.parametrize("action_noise", [None, "normal", "ou"])
def test_pendulum(pendulum_env, small_kwargs, action_noise):
    noise = {
        None: None,
        "normal": NormalActionNoise(np.zeros(1), 0.1 * np.ones(1)),
        "ou": OrnsteinUhlenbeckActionNoise(np.zeros(1), 0.1 * np.ones(1)),
    }[action_noise]
    model = NAF("MlpPolicy", pendulum_env, action_noise=noise, seed=0, **small_kwargs)
    assert isinstance(model.policy, NAFPolicy)
    assert isinstance(model.policy.naf_net, NAFNetwork) and isinstance(model.policy.naf_net_target, NAFNetwork)
    assert type(model.replay_buffer) is ReplayBuffer
    model.learn(total_timesteps=120)
    assert model.num_timesteps == 120
    assert model._n_updates == 120 - small_kwargs["learning_starts"]


def test_logged_keys(pendulum_env, small_kwargs, tmp_path):
    model = NAF("MlpPolicy", pendulum_env, seed=0, **small_kwargs)
    model.set_logger(configure(str(tmp_path), ["csv"]))
    model.learn(total_timesteps=160, log_interval=1)
    with open(tmp_path / "progress.csv") as file:
        rows = list(csv.DictReader(file))
    assert len(rows) == 3  # one dump per finished 50-step episode
    last = rows[-1]
    for key in LOGGED_KEYS:
        assert key in last, key
        assert np.isfinite(float(last[key])), key
    assert 0 < float(last["train/n_updates"]) <= model._n_updates
    assert np.isclose(float(last["train/learning_rate"]), 1e-3)
    assert 0.0 <= float(last["naf/mu_saturation"]) <= 1.0
    assert float(last["naf/advantage_mean"]) <= 0.0
    assert float(last["naf/mu_penalty"]) >= 0.0


def test_reacher(small_kwargs):
    env = gym.make("Reacher-v5")
    model = NAF("MlpPolicy", env, action_noise=NormalActionNoise(np.zeros(2), 0.1 * np.ones(2)), seed=0, **small_kwargs)
    model.learn(total_timesteps=100)
    assert model._n_updates > 0
    actions, _ = model.predict(env.observation_space.sample()[None], deterministic=True)
    assert actions.shape == (1, 2)


def test_multi_env(small_kwargs):
    env = make_vec_env("Pendulum-v1", n_envs=2, seed=0, env_kwargs={"max_episode_steps": 50})
    model = NAF("MlpPolicy", env, action_noise=NormalActionNoise(np.zeros(1), 0.1 * np.ones(1)), seed=0, **small_kwargs)
    model.learn(total_timesteps=150)
    assert model.num_timesteps >= 150
    assert model.replay_buffer.n_envs == 2
    assert model._n_updates > 0


@pytest.mark.parametrize("gradient_steps", [-1, 3])
@pytest.mark.parametrize("train_freq", [4, (1, "episode")])
def test_train_freq(pendulum_env, small_kwargs, train_freq, gradient_steps):
    small_kwargs["gradient_steps"] = gradient_steps
    model = NAF("MlpPolicy", pendulum_env, train_freq=train_freq, seed=0, **small_kwargs)
    model.learn(total_timesteps=120)
    assert model._n_updates > 0


def test_vec_normalize(small_kwargs):
    env = VecNormalize(make_vec_env("Pendulum-v1", n_envs=1, seed=0, env_kwargs={"max_episode_steps": 50}), gamma=0.99)
    model = NAF("MlpPolicy", env, seed=0, **small_kwargs)
    model.learn(total_timesteps=100)
    assert model.get_vec_normalize_env() is env
    assert model._n_updates > 0
    assert env.obs_rms.count > 50


def test_n_steps(pendulum_env, small_kwargs):
    model = NAF("MlpPolicy", pendulum_env, n_steps=3, seed=0, **small_kwargs)
    assert isinstance(model.replay_buffer, NStepReplayBuffer)
    model.learn(total_timesteps=100)
    assert model._n_updates > 0


def test_optimize_memory_usage(pendulum_env, small_kwargs):
    model = NAF(
        "MlpPolicy",
        pendulum_env,
        optimize_memory_usage=True,
        replay_buffer_kwargs={"handle_timeout_termination": False},
        seed=0,
        **small_kwargs,
    )
    assert model.replay_buffer.optimize_memory_usage
    model.learn(total_timesteps=100)
    assert model._n_updates > 0


def test_huber_loss(pendulum_env, small_kwargs):
    model = NAF("MlpPolicy", pendulum_env, loss="huber", huber_delta=0.5, seed=0, **small_kwargs)
    model.learn(total_timesteps=100)
    assert model._n_updates > 0


@pytest.mark.parametrize("max_grad_norm", [None, 1e-3])
def test_max_grad_norm(pendulum_env, small_kwargs, max_grad_norm):
    """With plain SGD a step moves the parameters by lr * |clipped grad| <= lr * max_grad_norm."""
    learning_rate = 1e-2
    small_kwargs["learning_starts"] = 200
    small_kwargs["policy_kwargs"].update(optimizer_class=th.optim.SGD)
    model = NAF("MlpPolicy", pendulum_env, learning_rate=learning_rate, max_grad_norm=max_grad_norm, seed=0, **small_kwargs)
    model.learn(total_timesteps=100)  # buffer only
    before = th.cat([p.detach().flatten().clone() for p in model.policy.naf_net.parameters()])
    model.train(gradient_steps=1, batch_size=32)
    after = th.cat([p.detach().flatten() for p in model.policy.naf_net.parameters()])
    step_norm = th.linalg.vector_norm(after - before).item()
    assert step_norm > 0
    if max_grad_norm is None:
        # Pendulum's initial TD errors are large: an unclipped step is far bigger than the clipped bound
        assert step_norm > 10 * learning_rate * 1e-3
    else:
        assert step_norm <= learning_rate * max_grad_norm * (1 + 1e-4)


def test_batch_norm(pendulum_env, small_kwargs):
    small_kwargs["policy_kwargs"].update(batch_norm=True)
    model = NAF("MlpPolicy", pendulum_env, seed=0, **small_kwargs)
    online, target = model.policy.naf_net, model.policy.naf_net_target
    assert any(isinstance(module, th.nn.BatchNorm1d) for module in online.modules())
    model.learn(total_timesteps=100)
    online_stats = {name: buf for name, buf in online.named_buffers() if "running_" in name or "num_batches" in name}
    target_stats = dict(target.named_buffers())
    assert len(online_stats) > 0
    for name, value in online_stats.items():
        if "running_" in name:
            assert th.equal(target_stats[name], value), name
    # The statistics did move during training (so the equality above is not the initial state)
    assert any(not th.allclose(value, th.zeros_like(value)) for name, value in online_stats.items() if "running_mean" in name)
    # The target network always runs in evaluation mode
    assert not target.training and all(not module.training for module in target.modules())
    # Acting does not update the running statistics
    stats_before = {name: value.clone() for name, value in online_stats.items()}
    model.predict(np.stack([pendulum_env.observation_space.sample() for _ in range(8)]), deterministic=True)
    for name, value in online.named_buffers():
        if name in stats_before:
            assert th.equal(value, stats_before[name]), name


def test_separate_towers(pendulum_env, small_kwargs):
    small_kwargs["policy_kwargs"].update(net_arch={"v": [16, 16], "mu": [32], "l": [8]})
    model = NAF("MlpPolicy", pendulum_env, seed=0, **small_kwargs)
    net = model.policy.naf_net
    assert not net.shared
    assert [m.out_features for m in net.v_tower if isinstance(m, th.nn.Linear)] == [16, 16]
    assert [m.out_features for m in net.mu_tower if isinstance(m, th.nn.Linear)] == [32]
    assert [m.out_features for m in net.l_tower if isinstance(m, th.nn.Linear)] == [8]
    v_head_before = net.v_head.weight.detach().clone()
    model.learn(total_timesteps=100)
    assert not th.equal(net.v_head.weight, v_head_before)


def test_callbacks_and_evaluate_policy(tmp_path, small_kwargs):
    eval_env = Monitor(gym.make("Pendulum-v1", max_episode_steps=50))
    env = gym.make("Pendulum-v1", max_episode_steps=50)
    eval_callback = EvalCallback(
        eval_env, n_eval_episodes=1, eval_freq=60, log_path=str(tmp_path / "eval"), best_model_save_path=str(tmp_path / "best")
    )
    checkpoint_callback = CheckpointCallback(save_freq=60, save_path=str(tmp_path / "ckpt"), name_prefix="naf")
    model = NAF("MlpPolicy", env, seed=0, **small_kwargs)
    model.learn(total_timesteps=120, callback=[eval_callback, checkpoint_callback])
    assert os.path.isfile(tmp_path / "eval" / "evaluations.npz")
    assert os.path.isfile(tmp_path / "best" / "best_model.zip")
    assert os.path.isfile(tmp_path / "ckpt" / "naf_60_steps.zip")
    assert os.path.isfile(tmp_path / "ckpt" / "naf_120_steps.zip")
    assert len(eval_callback.evaluations_results) == 2
    mean_reward, std_reward = evaluate_policy(model, eval_env, n_eval_episodes=2)
    assert np.isfinite(mean_reward) and np.isfinite(std_reward)
    # Pendulum's reward is in [-16.3, 0] per step
    assert -16.3 * 50 <= mean_reward <= 0


def test_progress_bar(pendulum_env, small_kwargs):
    model = NAF("MlpPolicy", pendulum_env, seed=0, **small_kwargs)
    model.learn(total_timesteps=60, progress_bar=True)
    assert model.num_timesteps == 60


def test_tensorboard(pendulum_env, small_kwargs, tmp_path):
    pytest.importorskip("tensorboard")
    model = NAF("MlpPolicy", pendulum_env, tensorboard_log=str(tmp_path), seed=0, **small_kwargs)
    model.learn(total_timesteps=110, log_interval=1)
    run_dir = tmp_path / "NAF_1"
    assert run_dir.is_dir()
    assert any(name.startswith("events.out.tfevents") for name in os.listdir(run_dir))


def test_her_dict_obs(small_kwargs):
    env = BitFlippingEnv(n_bits=4, continuous=True, max_steps=4)
    small_kwargs["learning_starts"] = 40
    model = NAF(
        "MultiInputPolicy",
        env,
        replay_buffer_class=HerReplayBuffer,
        replay_buffer_kwargs={"n_sampled_goal": 2, "goal_selection_strategy": "future"},
        seed=0,
        **small_kwargs,
    )
    assert isinstance(model.policy, MultiInputPolicy)
    model.learn(total_timesteps=100)
    assert isinstance(model.replay_buffer, HerReplayBuffer)
    assert model._n_updates > 0
    obs, _ = env.reset()
    action, _ = model.predict(obs, deterministic=True)
    assert action.shape == env.action_space.shape


def test_cnn_policy(small_kwargs):
    env = FakeImageEnv(discrete=False, screen_height=36, screen_width=36)
    small_kwargs.update(buffer_size=200, batch_size=8, learning_starts=20)
    small_kwargs["policy_kwargs"].update(features_extractor_kwargs={"features_dim": 32})
    model = NAF("CnnPolicy", env, seed=0, **small_kwargs)
    assert isinstance(model.policy, CnnPolicy)
    model.learn(total_timesteps=40)
    assert model._n_updates > 0
    obs, _ = env.reset()
    action, _ = model.predict(obs, deterministic=True)
    assert action.shape == env.action_space.shape


def test_predict_squashes_then_unscales(pendulum_env, small_kwargs, randomize_params):
    """Pendulum's actions are in [-2, 2]: mu in [-1, 1] is unscaled to them, not clipped."""
    model = NAF("MlpPolicy", pendulum_env, seed=0, **small_kwargs)
    policy = model.policy
    low, high = pendulum_env.action_space.low, pendulum_env.action_space.high
    assert policy.squash_output
    obs = np.stack([pendulum_env.observation_space.sample() for _ in range(32)])
    for bias, bound in ((10.0, high), (-10.0, low)):
        with th.no_grad():
            policy.naf_net.head.bias[1] = bias
        actions, _ = model.predict(obs, deterministic=True)
        np.testing.assert_allclose(actions, np.broadcast_to(bound, actions.shape), atol=1e-3)
    # In between: predict = low + (mu + 1) / 2 * (high - low)
    with th.no_grad():
        policy.naf_net.head.bias[1] = 0.0
    randomize_params(policy.naf_net, scale=0.2)
    actions, _ = model.predict(obs, deterministic=True)
    with th.no_grad():
        mu = policy.naf_net.mu(th.as_tensor(obs)).numpy()
    assert np.any((np.abs(mu) > 0.2) & (np.abs(mu) < 0.9))  # away from both the centre and the bounds
    np.testing.assert_allclose(actions, low + (mu + 1.0) / 2.0 * (high - low), rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(policy.unscale_action(mu), actions, rtol=1e-5, atol=1e-5)
    assert np.all(actions >= low) and np.all(actions <= high)


def test_exploration_stores_scaled_actions(small_kwargs):
    """The env gets actions in its own bounds; the buffer stores them in the scaled [-1, 1] space."""
    env = ActionRecorder(gym.make("Pendulum-v1", max_episode_steps=50))
    small_kwargs.update(learning_starts=20)
    model = NAF("MlpPolicy", env, action_noise=NormalActionNoise(np.zeros(1), 3.0 * np.ones(1)), seed=0, **small_kwargs)
    with th.no_grad():
        model.policy.naf_net.head.bias[1] = 10.0  # mu = +1 (scaled), i.e. +2 in Pendulum's units
    model.learn(total_timesteps=60)
    env_actions = np.concatenate(env.actions)
    stored = model.replay_buffer.actions[:60, 0, 0]
    assert np.all(np.abs(stored) <= 1.0)
    assert np.all(np.abs(env_actions) <= 2.0)
    np.testing.assert_allclose(env_actions, 2.0 * stored, rtol=1e-5, atol=1e-6)
    # After learning_starts: mu(x) + big noise, clipped in the scaled space: many actions at the bound +2
    assert np.mean(np.isclose(env_actions[20:], 2.0)) > 0.3
    assert np.abs(env_actions[20:]).max() > 1.5


def test_predict_matches_mu_without_noise(pendulum_env, small_kwargs):
    """Without noise, exploration after learning_starts is exactly the greedy action mu(x)."""
    env = ActionRecorder(gym.make("Pendulum-v1", max_episode_steps=50))
    small_kwargs.update(learning_starts=0)  # act with mu from the first step
    model = NAF("MlpPolicy", env, learning_rate=0.0, seed=0, **small_kwargs)  # lr = 0: mu is fixed during the run
    with th.no_grad():
        model.policy.naf_net.head.bias[1] = 0.7
    model.learn(total_timesteps=30)
    assert model._n_updates > 0
    observations = model.replay_buffer.observations[:30, 0]
    greedy, _ = model.predict(observations, deterministic=True)
    np.testing.assert_allclose(np.stack(env.actions), greedy, rtol=1e-5, atol=1e-6)


class DropoutExtractor(BaseFeaturesExtractor):
    """A features extractor whose forward depends on train/eval mode."""

    def __init__(self, observation_space, features_dim: int = 16):
        super().__init__(observation_space, features_dim)
        self.net = th.nn.Sequential(
            th.nn.Flatten(), th.nn.Linear(int(np.prod(observation_space.shape)), features_dim), th.nn.Dropout(0.5)
        )

    def forward(self, observations):
        return self.net(observations)


def test_custom_extractor_train_eval_mode(pendulum_env, small_kwargs):
    """A mode-dependent extractor (dropout) is switched to eval mode for acting and to train mode for updates."""
    small_kwargs["policy_kwargs"].update(features_extractor_class=DropoutExtractor)
    model = NAF("MlpPolicy", pendulum_env, seed=0, **small_kwargs)
    model.learn(total_timesteps=80)
    assert model._n_updates > 0
    obs = np.stack([pendulum_env.observation_space.sample() for _ in range(64)])
    first, _ = model.predict(obs, deterministic=True)
    second, _ = model.predict(obs, deterministic=True)
    np.testing.assert_array_equal(first, second)
    assert not model.policy.naf_net.features_extractor.training
    model.policy.set_training_mode(True)
    assert model.policy.naf_net.features_extractor.training
    assert not model.policy.naf_net_target.training
    with th.no_grad():
        noisy = [model.policy.naf_net.mu(th.as_tensor(obs)) for _ in range(2)]
    assert not th.equal(*noisy)  # dropout is active in training mode


def test_default_architecture_is_three_towers_of_200():
    model = NAF("MlpPolicy", "Pendulum-v1", learning_starts=10)
    assert model.policy.net_arch == {"v": [200, 200], "mu": [200, 200], "l": [200, 200]}
    net = model.policy.naf_net
    assert not net.shared
    widths = [m.out_features for m in net.v_tower if isinstance(m, th.nn.Linear)]
    assert widths == [200, 200]
    assert all(isinstance(m, (th.nn.Linear, th.nn.ReLU)) for tower in (net.v_tower, net.mu_tower, net.l_tower) for m in tower)
