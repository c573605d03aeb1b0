"""MPCController (iLQG in receding-horizon mode on the true model) and MPCEpisodeCallback (MPC-x episodes in
NAF's replay buffer)."""

from collections.abc import Callable

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3 import TD3, HerReplayBuffer
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.envs import BitFlippingEnv
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecNormalize

from sb3_naf import NAF
from sb3_naf.callbacks import MPCEpisodeCallback, default_mpc_factory
from sb3_naf.control import MPCController
from sb3_naf.dynamics import MujocoModel


def test_mpc_reaches_the_target_on_reacher() -> None:
    """One episode of MPC (H = 20, one iLQG iteration per step) brings the fingertip within 1 cm of the target."""
    env = gym.make("Reacher-v5")
    model = MujocoModel(env, fd_method="forward")
    mpc = MPCController(model, env, horizon=20, iterations=1)
    obs, _ = env.reset(seed=0)
    start_distance = np.linalg.norm(obs[-3:])
    total, done = 0.0, False
    while not done:
        action, _ = mpc.predict(obs)
        assert env.action_space.contains(action)
        obs, reward, terminated, truncated, _ = env.step(action)
        total += float(reward)
        done = terminated or truncated
    final_distance = np.linalg.norm(obs[-3:])  # fingertip - target
    assert final_distance < 0.01 < start_distance, (start_distance, final_distance)
    assert mpc.n_failures == 0 and mpc.n_steps == 50


def test_ilqg_never_increases_the_cost_on_reacher() -> None:
    env = gym.make("Reacher-v5")
    env.reset(seed=1)
    model = MujocoModel(env)
    mpc = MPCController(model, env, horizon=15, iterations=1)
    result = mpc.ilqg.solve(model.get_state(), np.zeros((15, 2)), max_iterations=8)
    assert np.all(np.diff(result.reward_history) >= 0), result.reward_history
    assert result.reward_history[-1] > result.reward_history[0]


def test_mpc_works_with_evaluate_policy_and_resets_plans() -> None:
    vec_env = DummyVecEnv([lambda: Monitor(gym.make("Reacher-v5"))])
    model = MujocoModel(vec_env.envs[0], fd_method="forward")
    mpc = MPCController(model, vec_env, horizon=8, iterations=1)
    mean, _ = evaluate_policy(mpc, vec_env, n_eval_episodes=1)  # type: ignore[arg-type]
    assert np.isfinite(mean)
    mpc.plans[0][:] = 0.7
    mpc.predict(np.zeros((1, 10)), episode_start=np.array([True]))
    assert mpc.last_results[0] is not None
    with pytest.raises(ValueError, match="observations"):
        mpc.predict(np.zeros((2, 10)))


class ConstantController:
    """Test controller: a fixed action in env units."""

    def __init__(self, action: np.ndarray) -> None:
        self.action = action
        self.resets = 0

    def reset(self) -> None:
        self.resets += 1

    def predict(self, obs, state=None, episode_start=None, deterministic=True):
        return self.action.copy(), None


def constant_factory(action: np.ndarray) -> tuple[Callable[[gym.Env], ConstantController], list[ConstantController]]:
    """A controller factory of ConstantController(action), and the list of the controllers it made."""
    controllers: list[ConstantController] = []

    def factory(env: gym.Env) -> ConstantController:
        controllers.append(ConstantController(action))
        return controllers[-1]

    return factory, controllers


def test_callback_injects_mpc_episodes_with_sb3_storage(small_kwargs: dict) -> None:
    """InvertedPendulum-v5: bounds [-3, 3] (scaling is visible), terminations (not timeouts) when the pole falls."""
    factory, controllers = constant_factory(np.array([2.4], dtype=np.float32))
    callback = MPCEpisodeCallback(0.5, controller_factory=factory, seed=3)
    model = NAF("MlpPolicy", "InvertedPendulum-v5", seed=0, **{**small_kwargs, "learning_starts": 10})
    model.learn(60, callback=callback)
    buffer = model.replay_buffer
    n = buffer.size()
    assert callback.n_mpc_episodes >= 1
    assert callback.n_mpc_episodes == callback.n_agent_episodes  # x = 0.5: one MPC episode per NAF episode
    assert n == model.num_timesteps + callback.n_mpc_timesteps  # MPC steps are not in num_timesteps
    scaled = buffer.actions[:n, 0, 0]
    mpc_rows = np.isclose(scaled, 0.8)  # 2.4 in [-3, 3] is 0.8 in [-1, 1]
    assert mpc_rows.sum() == callback.n_mpc_timesteps
    assert np.all(np.abs(scaled) <= 1.0)
    # Every MPC episode ends with a termination (the pole falls under a constant push), not a timeout.
    ends = np.flatnonzero(mpc_rows & (buffer.dones[:n, 0] == 1))
    assert len(ends) == callback.n_mpc_episodes
    assert np.all(buffer.timeouts[:n, 0][mpc_rows] == 0)
    # Raw observations: next_obs of a row is the obs of the following row inside an MPC episode.
    first = np.flatnonzero(mpc_rows)[0]
    np.testing.assert_array_equal(buffer.next_observations[first, 0], buffer.observations[first + 1, 0])
    assert controllers[0].resets == callback.n_mpc_episodes
    assert model._n_updates > 0


def test_callback_marks_timeouts_and_nstep_buffer(small_kwargs: dict) -> None:
    """Reacher-v5 never terminates: MPC episodes end in a timeout, stored as TimeLimit.truncated; n-step buffer."""
    callback = MPCEpisodeCallback(0.5, controller_factory=lambda env: ConstantController(np.zeros(2, np.float32)))
    model = NAF("MlpPolicy", "Reacher-v5", seed=0, n_steps=3, **small_kwargs)
    model.learn(100, callback=callback)
    buffer = model.replay_buffer
    assert type(buffer).__name__ == "NStepReplayBuffer"
    assert callback.n_mpc_episodes == 2 and callback.n_mpc_timesteps == 100
    n = buffer.size()
    assert n == 200
    assert buffer.dones[:n, 0].sum() == 4 and buffer.timeouts[:n, 0].sum() == 4
    np.testing.assert_array_equal(np.flatnonzero(buffer.dones[:n, 0]), [49, 99, 149, 199])


def test_callback_with_true_mpc_on_reacher(small_kwargs: dict) -> None:
    callback = MPCEpisodeCallback(0.5, controller_factory=default_mpc_factory(horizon=5, fd_method="forward"))
    model = NAF("MlpPolicy", "Reacher-v5", seed=0, **small_kwargs)
    model.learn(50, callback=callback)
    assert callback.n_mpc_episodes == 1 and callback.n_mpc_timesteps == 50
    # MPC is a good controller: its episode beats a random-action Reacher episode (about -43 on average) clearly.
    assert callback.mpc_returns[0] > -20.0


def test_callback_setup_errors(small_kwargs: dict) -> None:
    with pytest.raises(ValueError, match="mpc_fraction"):
        MPCEpisodeCallback(1.5)
    kwargs = {**small_kwargs, "learning_starts": 1}
    fixed = lambda env: ConstantController(np.zeros(2, np.float32))  # noqa: E731
    with pytest.raises(ValueError, match="n_envs=1"):
        NAF("MlpPolicy", make_vec_env("Reacher-v5", n_envs=2), **kwargs).learn(10, callback=MPCEpisodeCallback(0.5, fixed))
    her_env = BitFlippingEnv(n_bits=4, continuous=True, max_steps=4)
    her = NAF("MultiInputPolicy", her_env, replay_buffer_class=HerReplayBuffer, **kwargs)
    with pytest.raises(TypeError, match="HerReplayBuffer"):
        her.learn(10, callback=MPCEpisodeCallback(0.5, fixed))
    with pytest.raises(ValueError, match="optimize_memory_usage"):
        NAF(
            "MlpPolicy",
            "Reacher-v5",
            optimize_memory_usage=True,
            replay_buffer_kwargs={"handle_timeout_termination": False},
            **kwargs,
        ).learn(10, callback=MPCEpisodeCallback(0.5, fixed))


@pytest.mark.parametrize("train_on_mpc_steps", [True, False])
def test_callback_trains_on_injected_mpc_steps(small_kwargs: dict, train_on_mpc_steps: bool) -> None:
    """x < 1: the gradient steps for injected MPC steps follow train_freq / gradient_steps (fractions carried)."""
    kwargs = {**small_kwargs, "learning_starts": 10, "train_freq": 4, "gradient_steps": 1}
    callback = MPCEpisodeCallback(
        0.5, lambda env: ConstantController(np.zeros(2, np.float32)), train_on_mpc_steps=train_on_mpc_steps
    )
    model = NAF("MlpPolicy", "Reacher-v5", seed=0, **kwargs)
    model.learn(100, callback=callback)
    assert callback.n_mpc_timesteps == 100
    # Two 50-step MPC episodes at one update per 4 steps: 12.5 -> 12, then 12.5 + 0.5 carried -> 13.
    assert callback.n_mpc_gradient_steps == (25 if train_on_mpc_steps else 0)
    # SB3's own: one update per 4-step rollout after learning_starts (rollouts ending at 12, 16, ..., 100).
    assert model._n_updates == 23 + callback.n_mpc_gradient_steps
    assert callback.total_timesteps == 200


def test_mpc_one_collects_every_episode_with_the_controller(small_kwargs: dict) -> None:
    """MPC-1 on InvertedPendulum-v5 (bounds [-3, 3]): every action NAF takes and stores is the controller's."""
    factory, controllers = constant_factory(np.array([2.4], dtype=np.float32))
    callback = MPCEpisodeCallback(1.0, controller_factory=factory)
    model = NAF("MlpPolicy", "InvertedPendulum-v5", seed=0, **{**small_kwargs, "learning_starts": 10})
    model.learn(80, callback=callback)
    buffer = model.replay_buffer
    n = buffer.size()
    # The MPC steps are the algorithm's samples: all of them, in num_timesteps, none of mu's.
    assert n == model.num_timesteps == callback.n_mpc_timesteps == callback.total_timesteps == 80
    np.testing.assert_allclose(buffer.actions[:n, 0, 0], 0.8)  # 2.4 in [-3, 3] is 0.8 in [-1, 1]
    assert callback.n_agent_episodes == 0
    assert callback.n_mpc_episodes == buffer.dones[:n, 0].sum() >= 2
    assert np.all(buffer.timeouts[:n, 0] == 0)  # the pole falls: terminations
    assert len(controllers) == 1 and controllers[0].resets == 1 + callback.n_mpc_episodes
    # Returns: Monitor's episodes (the training env's own) are the MPC episodes.
    np.testing.assert_allclose(list(callback.mpc_returns), [info["r"] for info in model.ep_info_buffer], rtol=1e-5)
    assert model._n_updates > 0  # NAF trained on them (SB3's loop, I updates per step after learning_starts)
    # The behaviour policy is NAF's again after the run: mu + noise, not the controller.
    assert model.behavior_policy is None
    model.learn(20, reset_num_timesteps=False)
    assert not np.allclose(model.replay_buffer.actions[n : n + 20, 0, 0], 0.8)


@pytest.mark.parametrize("setting", ["two_envs_nstep", "her"])
def test_mpc_one_with_vector_envs_and_any_buffer(small_kwargs: dict, setting: str) -> None:
    """MPC-1 goes through SB3's own storage, so n_envs > 1, n-step and HER buffers work (x < 1 refuses them)."""
    kwargs = {**small_kwargs, "learning_starts": 5}
    if setting == "her":
        env = BitFlippingEnv(n_bits=4, continuous=True, max_steps=4)
        action = np.full(4, 0.5, dtype=np.float32)
        model = NAF("MultiInputPolicy", env, replay_buffer_class=HerReplayBuffer, seed=0, **kwargs)
    else:
        action = np.array([0.1, -0.1], dtype=np.float32)
        model = NAF("MlpPolicy", make_vec_env("Reacher-v5", n_envs=2, seed=0), n_steps=3, seed=0, **kwargs)
    callback = MPCEpisodeCallback(1.0, controller_factory=lambda env: ConstantController(action))
    model.learn(40, callback=callback)
    n_envs = model.n_envs
    assert len(callback.controllers) == n_envs
    n = model.replay_buffer.size()
    assert n * n_envs == model.num_timesteps == callback.n_mpc_timesteps == 40
    scaled = model.policy.scale_action(action)
    np.testing.assert_allclose(model.replay_buffer.actions[:n], np.broadcast_to(scaled, (n, n_envs, len(action))))
    assert model._n_updates > 0


def test_mpc_one_controllers_see_raw_observations_under_vecnormalize(small_kwargs: dict) -> None:
    """Controllers act in env units: under VecNormalize they get the original observations, the ones SB3 stores."""
    seen: list[np.ndarray] = []

    class Recording(ConstantController):
        def predict(self, obs, state=None, episode_start=None, deterministic=True):
            seen.append(np.array(obs))
            return super().predict(obs)

    env = VecNormalize(make_vec_env("Reacher-v5", n_envs=1, seed=0))
    model = NAF("MlpPolicy", env, seed=0, **{**small_kwargs, "learning_starts": 5})
    model.learn(20, callback=MPCEpisodeCallback(1.0, lambda env: Recording(np.zeros(2, np.float32))))
    np.testing.assert_allclose(np.array(seen), model.replay_buffer.observations[:20, 0], rtol=1e-6)
    assert not np.allclose(np.array(seen), env.normalize_obs(np.array(seen)))


def test_mpc_one_behavior_policy_is_dropped_after_an_aborted_run(small_kwargs: dict) -> None:
    class Abort(BaseCallback):
        def _on_step(self) -> bool:
            raise RuntimeError("aborted")

    model = NAF("MlpPolicy", "Reacher-v5", seed=0, **{**small_kwargs, "learning_starts": 5})
    factory, _ = constant_factory(np.array([0.5, 0.5], dtype=np.float32))
    with pytest.raises(RuntimeError, match="aborted"):
        model.learn(10, callback=[MPCEpisodeCallback(1.0, factory), Abort()])
    assert model.behavior_policy is not None  # left by the aborted run...
    model.learn(20)
    assert model.behavior_policy is None  # ...and dropped by the next one: mu + noise acted
    n = model.replay_buffer.size()
    assert not np.allclose(model.replay_buffer.actions[n - 10 : n, 0], 0.5)
    user_policy = ConstantController(np.zeros(2, np.float32))
    model.behavior_policy = user_policy  # one set by the user is kept
    model.learn(5)
    assert model.behavior_policy is user_policy


def test_behavior_policy_is_not_saved(small_kwargs: dict, tmp_path) -> None:
    model = NAF("MlpPolicy", "Reacher-v5", **small_kwargs)
    model.behavior_policy = ConstantController(np.zeros(2, np.float32))
    model.save(tmp_path / "naf")
    assert NAF.load(tmp_path / "naf").behavior_policy is None


def test_mpc_one_with_true_mpc_on_reacher(small_kwargs: dict) -> None:
    factory = default_mpc_factory(horizon=5, noise_scale=0.02, seed=0, fd_method="forward")
    callback = MPCEpisodeCallback(1.0, controller_factory=factory)
    model = NAF("MlpPolicy", "Reacher-v5", seed=0, **{**small_kwargs, "learning_starts": 10})
    model.learn(50, callback=callback)
    assert callback.n_mpc_episodes == 1 and model.num_timesteps == 50
    assert callback.mpc_returns[0] > -20.0  # a random-action Reacher episode returns about -43
    assert model._n_updates > 0


def test_mpc_one_setup_errors(small_kwargs: dict) -> None:
    fixed = lambda env: ConstantController(np.zeros(2, np.float32))  # noqa: E731
    td3 = TD3("MlpPolicy", "Reacher-v5", learning_starts=1, batch_size=8)
    with pytest.raises(TypeError, match="behavior_policy"):
        td3.learn(10, callback=MPCEpisodeCallback(1.0, fixed))
    subproc = SubprocVecEnv([lambda: gym.make("Reacher-v5")])
    try:
        with pytest.raises(TypeError, match="DummyVecEnv"):
            NAF("MlpPolicy", subproc, **small_kwargs).learn(10, callback=MPCEpisodeCallback(1.0, fixed))
    finally:
        subproc.close()


def test_mpc_noise_is_the_eq2_linear_gaussian_controller() -> None:
    """predict(deterministic=False) samples N(u, -c Quu^-1) (Eq. (2)); deterministic=True is the noise-free plan."""
    env = gym.make("Reacher-v5")
    env.reset(seed=0)

    def controller(noise_scale: float, seed: int = 0) -> MPCController:
        model = MujocoModel(env, fd_method="forward")
        return MPCController(model, env, horizon=5, noise_scale=noise_scale, seed=seed)

    quiet, noisy, twin = controller(0.0), controller(0.02), controller(0.02)
    obs = np.zeros((1, 10))
    np.testing.assert_array_equal(quiet.predict(obs)[0], noisy.predict(obs, deterministic=True)[0])
    assert np.all(noisy.last_noise_std == 0)
    quiet.reset(), noisy.reset()
    planned = quiet.predict(obs, deterministic=False)[0]  # c = 0: no noise either way
    sampled = noisy.predict(obs, deterministic=False)[0]
    np.testing.assert_array_equal(sampled, twin.predict(obs, deterministic=False)[0])  # same seed, same draw
    assert not np.allclose(sampled, planned) and np.all(np.abs(sampled) <= 1.0)
    assert np.all(noisy.last_noise_std > 0)
    # The sampler's covariance is -c Quu^-1 (small c: clipping at the bounds is negligible).
    quu = np.array([[-0.3, 0.05], [0.05, -0.2]])
    noisy.noise_scale = 0.002
    draws = np.array([noisy.sample_action(np.zeros(2), quu) for _ in range(20000)])
    np.testing.assert_allclose(np.cov(draws.T), -0.002 * np.linalg.inv(quu), rtol=0.05, atol=2e-5)
    np.testing.assert_allclose(draws.mean(axis=0), 0.0, atol=3e-3)
    with pytest.raises(ValueError, match="noise_scale"):
        controller(-1.0)


def test_mpc_falls_back_to_the_last_plan_when_the_backward_pass_fails() -> None:
    """A reward convex in u (Quu positive definite) cannot be regularised to a maximum within mu_max: every solve
    reports failed_backward, and MPC applies the shifted previous plan instead of NaN or garbage."""
    env = gym.make("Reacher-v5")
    env.reset(seed=0)
    model = MujocoModel(env, reward_fn=lambda s, a, s2: 100.0 * np.sum(np.square(a), axis=1))
    mpc = MPCController(model, env, horizon=5, iterations=1, ilqg_kwargs={"mu_max": 1.0}, noise_scale=0.1)
    mpc.plans[0][:] = np.array([0.3, -0.2])
    action = mpc.act(model.get_state(), deterministic=False)  # no Eq. (2) noise around a fallback plan
    np.testing.assert_allclose(action, [0.3, -0.2])
    assert mpc.n_failures == 1 and mpc.last_results[0] is not None and mpc.last_results[0].failed_backward
